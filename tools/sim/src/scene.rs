//! Scenes: the ground under the robot's path, as a 2-D map (x, y) with depth.
//!
//! A [`Scene`] is layered media whose interfaces dip and undulate, buried [`Target`]s
//! (rebar, pipes and conduits at any angle, voids, stones, aggregate clutter) and
//! reflectors above the ground (cars, walls), which the radar's shield leaks a little of.
//! [`Environment`] presets, modelled on the paper's three sites, draw a scene from a seed.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Impedance of free space, Ω.
const FREE_SPACE_IMPEDANCE_OHM: f64 = 376.730_313;

/// A medium: relative permittivity and conductivity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Medium {
    /// Relative permittivity.
    pub eps_r: f64,
    /// Conductivity, S/m.
    pub conductivity_s_per_m: f64,
}

impl Medium {
    /// Wave speed, m/ns.
    pub fn velocity_m_per_ns(&self) -> f64 {
        crate::gpr::C_M_PER_NS / self.eps_r.sqrt()
    }

    /// Amplitude attenuation, Np/m (low-loss: α = σ/2 · √(μ₀/ε)).
    pub fn attenuation_per_m(&self) -> f64 {
        0.5 * self.conductivity_s_per_m * FREE_SPACE_IMPEDANCE_OHM / self.eps_r.sqrt()
    }

    /// The same medium with its permittivity scaled (moisture raises it).
    pub fn wetted(&self, eps_scale: f64) -> Self {
        Self {
            eps_r: self.eps_r * eps_scale,
            ..*self
        }
    }
}

/// One sinusoidal undulation of an interface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Undulation {
    /// Amplitude, m.
    pub amplitude_m: f64,
    /// Wavelength, m.
    pub wavelength_m: f64,
    /// Direction of the wave's crests' normal, rad from +x.
    pub heading_rad: f64,
    /// Phase, rad.
    pub phase_rad: f64,
}

/// An interface between two layers: its depth below the surface over the map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Interface {
    /// Depth at the origin, m.
    pub depth_m: f64,
    /// Dip: the depth's gradient (∂d/∂x, ∂d/∂y), m/m.
    pub dip: (f64, f64),
    /// Undulations added to the plane.
    pub undulations: Vec<Undulation>,
}

impl Interface {
    /// A flat interface at `depth_m`.
    pub fn flat(depth_m: f64) -> Self {
        Self {
            depth_m,
            dip: (0.0, 0.0),
            undulations: Vec::new(),
        }
    }

    /// Depth at (x, y), m.
    pub fn depth_at(&self, x_m: f64, y_m: f64) -> f64 {
        let waves: f64 = self
            .undulations
            .iter()
            .map(|u| {
                let along = x_m * u.heading_rad.cos() + y_m * u.heading_rad.sin();
                u.amplitude_m * (std::f64::consts::TAU * along / u.wavelength_m + u.phase_rad).sin()
            })
            .sum();
        self.depth_m + self.dip.0 * x_m + self.dip.1 * y_m + waves
    }
}

/// A cylinder: its axis a straight segment, horizontal or not (rebar, pipes, conduits;
/// above the ground, the edge of a car or the foot of a wall).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cylinder {
    /// One end of the axis (x, y, depth), m; depth is negative above the ground.
    pub from_m: [f64; 3],
    /// The other end, m.
    pub to_m: [f64; 3],
    /// Radius, m.
    pub radius_m: f64,
    /// Reflection coefficient at its surface (metal: −1; an air-filled pipe: positive).
    pub reflection: f64,
}

/// A sphere: a stone, a void, a grain of aggregate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sphere {
    /// Centre (x, y, depth), m.
    pub centre_m: [f64; 3],
    /// Radius, m.
    pub radius_m: f64,
    /// Reflection coefficient at its surface (an air void: positive).
    pub reflection: f64,
}

/// A flat horizontal void or delamination: its top face, a rectangle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plate {
    /// Corners (x_min, x_max, y_min, y_max), m.
    pub extent_m: [f64; 4],
    /// Depth of the face, m.
    pub depth_m: f64,
    /// Reflection coefficient at the face (an air gap under concrete: positive).
    pub reflection: f64,
}

/// Something that reflects the radar's wave.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Target {
    /// A cylinder.
    Cylinder(Cylinder),
    /// A sphere.
    Sphere(Sphere),
    /// A flat void.
    Plate(Plate),
}

/// A reflector above the ground, seen only for part of a sequence (a car parks and
/// leaves, someone stands by a wall): the non-repeatable reflections of a garage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AboveGround {
    /// Its shape: a cylinder with negative depths.
    pub target: Cylinder,
    /// When it is there, s from the start of the sequence.
    pub present_s: (f64, f64),
}

/// The map of the ground under a path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scene {
    /// Media from the surface down; one more than `interfaces`.
    pub media: Vec<Medium>,
    /// Interfaces between consecutive media, top first.
    pub interfaces: Vec<Interface>,
    /// What is buried.
    pub targets: Vec<Target>,
    /// What stands above the ground.
    pub above_ground: Vec<AboveGround>,
    /// The mapped area (x_min, x_max, y_min, y_max), m.
    pub bounds_m: [f64; 4],
}

/// Minimum thickness the layers keep where interfaces would cross, m.
const MIN_THICKNESS_M: f64 = 0.005;

impl Scene {
    /// Homogeneous ground of one medium over `bounds_m`, with targets.
    pub fn uniform(medium: Medium, targets: Vec<Target>, bounds_m: [f64; 4]) -> Self {
        Self {
            media: vec![medium],
            interfaces: Vec::new(),
            targets,
            above_ground: Vec::new(),
            bounds_m,
        }
    }

    /// Interface depths at (x, y), top first, kept in order.
    pub fn depths_at(&self, x_m: f64, y_m: f64) -> Vec<f64> {
        let mut last = 0.0f64;
        self.interfaces
            .iter()
            .map(|i| {
                last = i.depth_at(x_m, y_m).max(last + MIN_THICKNESS_M);
                last
            })
            .collect()
    }
}

/// The three sites of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Environment {
    /// A basement (nsh_b): a slab on grade over compacted gravel, with welded wire mesh,
    /// aggregate, sawn control joints, shrinkage cracks and utilities below.
    Basement,
    /// A factory floor (nsh_h): rebar mats, conduits, strong layering.
    Factory,
    /// A parking garage (gates_g): repetitive rebar, reflections from cars and walls.
    Garage,
}

impl Environment {
    /// Every environment.
    pub const ALL: [Environment; 3] = [
        Environment::Basement,
        Environment::Factory,
        Environment::Garage,
    ];

    /// The name used on the command line and in metadata.
    pub fn name(self) -> &'static str {
        match self {
            Environment::Basement => "basement",
            Environment::Factory => "factory",
            Environment::Garage => "garage",
        }
    }

    /// The environment called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// Draws a scene of this environment over `bounds_m` (x_min, x_max, y_min, y_max).
    pub fn scene(self, bounds_m: [f64; 4], rng: &mut ChaCha8Rng) -> Scene {
        let area = (bounds_m[1] - bounds_m[0]) * (bounds_m[3] - bounds_m[2]);
        let mut draw = Draw { rng, bounds_m };
        let mut targets = Vec::new();
        let mut above_ground = Vec::new();
        let (media, interfaces) = match self {
            Environment::Basement => {
                let slab = draw.medium((5.5, 6.5), (0.003, 0.008));
                let gravel = draw.medium((6.5, 8.0), (0.003, 0.01));
                let soil = draw.medium((9.0, 14.0), (0.01, 0.03));
                let base = draw.interface(0.10..0.15, 0.005, 0.005);
                let top = base.depth_m;
                let gravel_bottom = draw.interface(top + 0.1..top + 0.2, 0.01, 0.01);
                // Welded wire mesh, 150 mm squares of 3–5 mm wire, each wire up to 1.5 cm
                // higher at one end than the other (the mesh is walked on during the pour).
                let angle = draw.rng.random_range(0.0..std::f64::consts::FRAC_PI_2);
                let mesh = Mat {
                    depth: 0.3 * top..0.6 * top,
                    angle,
                    spacing_m: 0.15,
                    jitter_m: 0.01,
                    radius_m: 0.0015..0.0025,
                    sag_m: 0.015,
                };
                draw.rebar_mat(&mut targets, mesh);
                draw.clutter(&mut targets, area * 40.0, 0.01..top, 0.06);
                draw.control_joints(&mut targets, angle, 3.0..4.5, top);
                for _ in 0..(area * 0.1).ceil() as usize {
                    draw.crack(&mut targets);
                }
                // Stones in the gravel base and below it; utilities under the slab.
                draw.stones(&mut targets, area * 3.0, top..top + 0.2);
                draw.stones(&mut targets, area * 0.4, top + 0.2..0.8);
                for _ in 0..(area * 0.05).ceil() as usize {
                    let reflection = if draw.rng.random_bool(0.5) { 0.4 } else { -1.0 };
                    draw.pipe(&mut targets, top + 0.05..0.6, reflection);
                }
                (vec![slab, gravel, soil], vec![base, gravel_bottom])
            }
            Environment::Factory => {
                let slab = draw.medium((6.0, 8.0), (0.005, 0.015));
                let base = draw.medium((8.0, 10.0), (0.005, 0.01));
                let subgrade = draw.medium((12.0, 18.0), (0.02, 0.05));
                let slab_base = draw.interface(0.15..0.25, 0.02, 0.015);
                let top = slab_base.depth_m;
                let base_bottom = draw.interface(top + 0.15..top + 0.3, 0.03, 0.02);
                let spacing = draw.rng.random_range(0.2..0.35);
                let angle = draw.rng.random_range(0.0..std::f64::consts::FRAC_PI_2);
                draw.rebar_mat(&mut targets, Mat::rebar(0.05..0.08, angle, spacing, 0.03));
                draw.clutter(&mut targets, area * 25.0, 0.01..top, 0.06);
                draw.stones(&mut targets, area * 0.5, top..top + 0.5);
                for _ in 0..(area * 0.12).ceil() as usize {
                    let (depth, r) = (
                        0.1..0.45,
                        if draw.rng.random_bool(0.5) { 0.4 } else { -1.0 },
                    );
                    draw.pipe(&mut targets, depth, r);
                }
                for _ in 0..(area * 0.1).ceil() as usize {
                    draw.void(&mut targets, top);
                }
                (vec![slab, base, subgrade], vec![slab_base, base_bottom])
            }
            Environment::Garage => {
                let slab = draw.medium((6.0, 7.0), (0.004, 0.01));
                let base = draw.medium((8.0, 9.0), (0.005, 0.01));
                let subgrade = draw.medium((10.0, 14.0), (0.01, 0.03));
                let slab_base = draw.interface(0.2..0.3, 0.005, 0.005);
                let top = slab_base.depth_m;
                let base_bottom = draw.interface(top + 0.2..top + 0.4, 0.01, 0.01);
                // Top and bottom mats, laid square to the building.
                let spacing = draw.rng.random_range(0.15..0.2);
                let angle = draw.rng.random_range(0.0..std::f64::consts::FRAC_PI_2);
                draw.rebar_mat(&mut targets, Mat::rebar(0.05..0.07, angle, spacing, 0.005));
                let bottom = Mat::rebar(top - 0.06..top - 0.04, angle, spacing, 0.005);
                draw.rebar_mat(&mut targets, bottom);
                draw.clutter(&mut targets, area * 10.0, 0.01..top, 0.04);
                if draw.rng.random_bool(0.5) {
                    draw.pipe(&mut targets, 0.4..0.7, -1.0);
                }
                for _ in 0..(area * 0.08).ceil() as usize {
                    above_ground.push(draw.car());
                }
                (vec![slab, base, subgrade], vec![slab_base, base_bottom])
            }
        };
        Scene {
            media,
            interfaces,
            targets,
            above_ground,
            bounds_m,
        }
    }
}

/// A mat of bars or wires in two orthogonal sets.
struct Mat {
    /// Depth range its top set is drawn from, m.
    depth: std::ops::Range<f64>,
    /// Its first set's heading from the map's x axis, rad.
    angle: f64,
    /// Spacing of the bars, m.
    spacing_m: f64,
    /// Irregularity of the spacing, m.
    jitter_m: f64,
    /// Range of the bars' radius, m.
    radius_m: std::ops::Range<f64>,
    /// How far a bar's ends may lie above or below its mean depth, m.
    sag_m: f64,
}

impl Mat {
    /// Rebar: 8–16 mm bars, tied to chairs (5 mm of sag).
    fn rebar(depth: std::ops::Range<f64>, angle: f64, spacing_m: f64, jitter_m: f64) -> Self {
        Self {
            depth,
            angle,
            spacing_m,
            jitter_m,
            radius_m: 0.004..0.008,
            sag_m: 0.005,
        }
    }
}

/// Drawing scene parts from a generator within bounds.
struct Draw<'a> {
    rng: &'a mut ChaCha8Rng,
    bounds_m: [f64; 4],
}

impl Draw<'_> {
    fn medium(&mut self, eps_r: (f64, f64), conductivity: (f64, f64)) -> Medium {
        Medium {
            eps_r: self.rng.random_range(eps_r.0..eps_r.1),
            conductivity_s_per_m: self.rng.random_range(conductivity.0..conductivity.1),
        }
    }

    /// An interface at a depth in `depth`, with a dip of up to `max_dip` and two
    /// undulations of up to `amplitude_m`.
    fn interface(
        &mut self,
        depth: std::ops::Range<f64>,
        max_dip: f64,
        amplitude_m: f64,
    ) -> Interface {
        let depth_m = self.rng.random_range(depth);
        let dip = (
            self.rng.random_range(-max_dip..=max_dip),
            self.rng.random_range(-max_dip..=max_dip),
        );
        // The dip is about the map's centre, so the mean depth stays where it was drawn.
        let centre = self.centre();
        let undulations = (0..2)
            .map(|_| Undulation {
                amplitude_m: self.rng.random_range(0.0..=amplitude_m),
                wavelength_m: self.rng.random_range(1.0..6.0),
                heading_rad: self.rng.random_range(0.0..std::f64::consts::TAU),
                phase_rad: self.rng.random_range(0.0..std::f64::consts::TAU),
            })
            .collect();
        Interface {
            depth_m: depth_m - dip.0 * centre.0 - dip.1 * centre.1,
            dip,
            undulations,
        }
    }

    fn centre(&self) -> (f64, f64) {
        let b = self.bounds_m;
        ((b[0] + b[1]) / 2.0, (b[2] + b[3]) / 2.0)
    }

    /// A point in the map at a depth in `depth`.
    fn point(&mut self, depth: std::ops::Range<f64>) -> [f64; 3] {
        let b = self.bounds_m;
        [
            self.rng.random_range(b[0]..b[1]),
            self.rng.random_range(b[2]..b[3]),
            self.rng.random_range(depth),
        ]
    }

    /// Aggregate and moisture pockets: many small weak scatterers of either sign.
    fn clutter(
        &mut self,
        targets: &mut Vec<Target>,
        count: f64,
        depth: std::ops::Range<f64>,
        strength: f64,
    ) {
        for _ in 0..count.round() as usize {
            let centre_m = self.point(depth.clone());
            let reflection = self.rng.random_range(-strength..strength);
            let radius_m = self.rng.random_range(0.003..0.01);
            targets.push(Target::Sphere(Sphere {
                centre_m,
                radius_m,
                reflection,
            }));
        }
    }

    /// A delamination void, 5–30 cm across, just above the slab's base at `depth_m`.
    fn void(&mut self, targets: &mut Vec<Target>, depth_m: f64) {
        let [x, y, depth_m] = self.point(depth_m - 0.03..depth_m - 0.005);
        let (w, l) = (
            self.rng.random_range(0.05..0.3),
            self.rng.random_range(0.05..0.3),
        );
        targets.push(Target::Plate(Plate {
            extent_m: [x - w / 2.0, x + w / 2.0, y - l / 2.0, y + l / 2.0],
            depth_m,
            reflection: self.rng.random_range(0.3..0.5),
        }));
    }

    /// Stones: fewer, larger, stronger.
    fn stones(&mut self, targets: &mut Vec<Target>, count: f64, depth: std::ops::Range<f64>) {
        for _ in 0..count.round() as usize {
            let centre_m = self.point(depth.clone());
            let sign = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let reflection = sign * self.rng.random_range(0.1..0.3);
            let radius_m = self.rng.random_range(0.01..0.04);
            targets.push(Target::Sphere(Sphere {
                centre_m,
                radius_m,
                reflection,
            }));
        }
    }

    /// A pipe or conduit across the map at a random angle, at a depth in `depth`.
    fn pipe(&mut self, targets: &mut Vec<Target>, depth: std::ops::Range<f64>, reflection: f64) {
        let (cx, cy) = self.centre();
        let b = self.bounds_m;
        let reach = (b[1] - b[0]).hypot(b[3] - b[2]);
        let through = self.point(depth.clone());
        let heading: f64 = self.rng.random_range(0.0..std::f64::consts::PI);
        // It may slope a little along its run.
        let slope = self.rng.random_range(-0.02..0.02) * reach;
        let (dx, dy) = (heading.cos() * reach, heading.sin() * reach);
        let (x, y) = ((through[0] + cx) / 2.0, (through[1] + cy) / 2.0);
        let depth_m = through[2];
        targets.push(Target::Cylinder(Cylinder {
            from_m: [x - dx, y - dy, (depth_m - slope).max(0.05)],
            to_m: [x + dx, y + dy, (depth_m + slope).max(0.05)],
            radius_m: self.rng.random_range(0.015..0.05),
            reflection,
        }));
    }

    /// A mat (rebar or wire mesh) over the whole map.
    fn rebar_mat(&mut self, targets: &mut Vec<Target>, mat: Mat) {
        let Mat {
            depth,
            angle,
            spacing_m,
            jitter_m,
            radius_m,
            sag_m,
        } = mat;
        let b = self.bounds_m;
        let (cx, cy) = self.centre();
        let half = 0.5 * (b[1] - b[0]).hypot(b[3] - b[2]);
        let depth_m = self.rng.random_range(depth);
        let radius_m = self.rng.random_range(radius_m);
        for set in 0..2 {
            let (u, v) = {
                let a = angle + set as f64 * std::f64::consts::FRAC_PI_2;
                ((a.cos(), a.sin()), (-a.sin(), a.cos()))
            };
            // Bars of the lower set lie one diameter deeper.
            let z = depth_m + set as f64 * 2.0 * radius_m;
            let n = (half / spacing_m).ceil() as i64;
            for k in -n..=n {
                let offset = k as f64 * spacing_m + self.rng.random_range(-jitter_m..=jitter_m);
                let (px, py) = (cx + v.0 * offset, cy + v.1 * offset);
                let sag = self.rng.random_range(-sag_m..sag_m);
                targets.push(Target::Cylinder(Cylinder {
                    from_m: [px - u.0 * half, py - u.1 * half, z + sag],
                    to_m: [px + u.0 * half, py + u.1 * half, z - sag],
                    radius_m,
                    reflection: -1.0,
                }));
            }
        }
    }

    /// Sawn control joints in a grid turned by `angle`, `spacing` apart: each a thin air
    /// gap whose bottom edge, a quarter of the slab's `thickness_m` down, diffracts like a
    /// line.
    fn control_joints(
        &mut self,
        targets: &mut Vec<Target>,
        angle: f64,
        spacing: std::ops::Range<f64>,
        thickness_m: f64,
    ) {
        let b = self.bounds_m;
        let (cx, cy) = self.centre();
        let half = 0.5 * (b[1] - b[0]).hypot(b[3] - b[2]);
        for set in 0..2 {
            let a = angle + set as f64 * std::f64::consts::FRAC_PI_2;
            let (u, v) = ((a.cos(), a.sin()), (-a.sin(), a.cos()));
            let spacing_m = self.rng.random_range(spacing.clone());
            let first = self.rng.random_range(0.0..spacing_m);
            let n = (half / spacing_m).ceil() as i64;
            for k in -n..=n {
                let offset = first + k as f64 * spacing_m;
                let (px, py) = (cx + v.0 * offset, cy + v.1 * offset);
                targets.push(Target::Cylinder(Cylinder {
                    from_m: [px - u.0 * half, py - u.1 * half, 0.25 * thickness_m],
                    to_m: [px + u.0 * half, py + u.1 * half, 0.25 * thickness_m],
                    radius_m: 0.002,
                    reflection: self.rng.random_range(0.2..0.4),
                }));
            }
        }
    }

    /// A shrinkage crack: a short, shallow, weak line of air, 0.5–2 m long, anywhere.
    fn crack(&mut self, targets: &mut Vec<Target>) {
        let [x, y, depth_m] = self.point(0.01..0.04);
        let heading: f64 = self.rng.random_range(0.0..std::f64::consts::PI);
        let half = 0.5 * self.rng.random_range(0.5..2.0);
        let (dx, dy) = (heading.cos() * half, heading.sin() * half);
        targets.push(Target::Cylinder(Cylinder {
            from_m: [x - dx, y - dy, depth_m],
            to_m: [x + dx, y + dy, depth_m + self.rng.random_range(-0.01..0.01)],
            radius_m: 0.001,
            reflection: self.rng.random_range(0.1..0.25),
        }));
    }

    /// A car body or an overhead duct somewhere over the map, 0.5–1.5 m up, there for a
    /// while.
    fn car(&mut self) -> AboveGround {
        let [x, y, height] = self.point(0.5..1.5);
        let heading: f64 = self.rng.random_range(0.0..std::f64::consts::PI);
        let (dx, dy) = (heading.cos() * 2.0, heading.sin() * 2.0);
        let arrives = self.rng.random_range(-60.0..120.0);
        let stays = self.rng.random_range(20.0..120.0);
        AboveGround {
            target: Cylinder {
                from_m: [x - dx, y - dy, -height],
                to_m: [x + dx, y + dy, -height],
                radius_m: 0.05,
                reflection: -1.0,
            },
            present_s: (arrives, arrives + stays),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensors::seeded;

    #[test]
    fn interfaces_dip_and_undulate_but_never_cross() {
        let scene = Environment::Factory.scene([0.0, 10.0, -2.0, 2.0], &mut seeded(3));
        let (a, b) = (scene.depths_at(0.0, 0.0), scene.depths_at(10.0, 0.0));
        assert_eq!(a.len(), 2);
        assert!(
            a[0] != b[0],
            "a dipping interface changes depth along the map"
        );
        for x in 0..100 {
            let d = scene.depths_at(x as f64 * 0.1, 0.5);
            assert!(d[0] > 0.0 && d[1] - d[0] >= MIN_THICKNESS_M - 1e-12);
        }
    }

    #[test]
    fn presets_differ_as_the_sites_do() {
        let bounds = [0.0, 8.0, -2.0, 2.0];
        let count = |env: Environment| {
            let s = env.scene(bounds, &mut seeded(1));
            let bars = s
                .targets
                .iter()
                .filter(|t| matches!(t, Target::Cylinder(c) if c.radius_m < 0.01))
                .count();
            (bars, s.above_ground.len(), s.interfaces.len())
        };
        let (basement, factory, garage) = (
            count(Environment::Basement),
            count(Environment::Factory),
            count(Environment::Garage),
        );
        let mesh = |env: Environment| {
            let s = env.scene(bounds, &mut seeded(1));
            let wire = |c: &Cylinder| c.radius_m < 0.003 && c.reflection < 0.0;
            s.targets
                .iter()
                .filter(|t| matches!(t, Target::Cylinder(c) if wire(c)))
                .count()
        };
        assert!(
            mesh(Environment::Basement) > 0,
            "a slab on grade has wire mesh"
        );
        assert_eq!(mesh(Environment::Factory) + mesh(Environment::Garage), 0);
        assert!(garage.0 > factory.0, "a garage's rebar is denser");
        assert!(garage.1 > 0 && factory.1 == 0 && basement.1 == 0);
        assert_eq!(
            (factory.2, basement.2),
            (2, 2),
            "two interfaces: slab/base, base/subgrade"
        );
    }

    #[test]
    fn the_same_seed_draws_the_same_scene() {
        let b = [0.0, 5.0, -1.0, 1.0];
        assert_eq!(
            Environment::Garage.scene(b, &mut seeded(7)),
            Environment::Garage.scene(b, &mut seeded(7))
        );
        assert_ne!(
            Environment::Garage.scene(b, &mut seeded(7)),
            Environment::Garage.scene(b, &mut seeded(8))
        );
    }

    #[test]
    fn conductivity_attenuates_and_moisture_slows() {
        let concrete = Medium {
            eps_r: 6.5,
            conductivity_s_per_m: 0.01,
        };
        assert!((concrete.attenuation_per_m() - 0.739).abs() < 1e-3);
        assert!(concrete.wetted(1.1).velocity_m_per_ns() < concrete.velocity_m_per_ns());
    }
}
