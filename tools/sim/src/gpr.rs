//! The GPR forward model: a ground-coupled antenna pair over layered ground with buried
//! cylinders (rebar, pipes, conduits), with the direct air and ground waves.
//!
//! Each arrival is a Ricker wavelet at the antenna's centre frequency, delayed by its
//! travel time and scaled by a reflection coefficient, geometric spreading (1/√r, as for a
//! line in 2-D), attenuation `exp(-α r)` in each layer crossed, transmission losses through
//! the interfaces above it and the antenna's footprint (a cos² pattern about the vertical).
//! Paths are straight rays (refraction ignored: near-vertical at GPR offsets): transmitter
//! → reflection point → receiver, the reflection point being the nearest point of a
//! cylinder's surface, or the midpoint's foot on an interface.

use nalgebra::Vector3;

/// Speed of light, m/ns.
pub const C_M_PER_NS: f64 = 0.299_792_458;

/// A buried cylinder: its axis a horizontal segment at a depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    /// One end of the axis (x, y) at the surface, m.
    pub from_m: (f64, f64),
    /// The other end, m.
    pub to_m: (f64, f64),
    /// Depth of the axis below the surface, m.
    pub depth_m: f64,
    /// Radius, m.
    pub radius_m: f64,
    /// Reflection coefficient at its surface (metal: −1; an air-filled pipe: positive).
    pub reflection: f64,
}

impl Cylinder {
    /// The point `φ` radians round the cylinder from its top, in the cross-section that
    /// holds the axis point nearest to `p`.
    fn surface_point(&self, p: Vector3<f64>, phi: f64) -> Vector3<f64> {
        let a = Vector3::new(self.from_m.0, self.from_m.1, self.depth_m);
        let b = Vector3::new(self.to_m.0, self.to_m.1, self.depth_m);
        let ab = b - a;
        let w = (p - a).dot(&ab) / ab.norm_squared().max(f64::MIN_POSITIVE);
        let axis = a + ab * w.clamp(0.0, 1.0);
        let up = Vector3::new(0.0, 0.0, -1.0);
        let side = ab
            .cross(&up)
            .try_normalize(1e-12)
            .unwrap_or_else(Vector3::x);
        axis + (up * phi.cos() + side * phi.sin()) * self.radius_m
    }

    /// The specular point for a transmitter and a receiver: the surface point where the
    /// path `tx → P → rx` is shortest (Fermat), found by golden-section search round the top.
    fn specular(&self, tx: Vector3<f64>, rx: Vector3<f64>) -> Vector3<f64> {
        let mid = (tx + rx) / 2.0;
        let path = |phi: f64| {
            let p = self.surface_point(mid, phi);
            (p - tx).norm() + (p - rx).norm()
        };
        let ratio = (5f64.sqrt() - 1.0) / 2.0;
        let (mut lo, mut hi) = (-1.5, 1.5);
        for _ in 0..60 {
            let (m1, m2) = (hi - ratio * (hi - lo), lo + ratio * (hi - lo));
            if path(m1) < path(m2) {
                hi = m2;
            } else {
                lo = m1;
            }
        }
        self.surface_point(mid, (lo + hi) / 2.0)
    }
}

/// One layer of the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layer {
    /// Thickness, m (the last layer extends without end).
    pub thickness_m: f64,
    /// Relative permittivity.
    pub eps_r: f64,
    /// Attenuation, 1/m.
    pub attenuation_per_m: f64,
}

impl Layer {
    /// Wave speed, m/ns.
    pub fn velocity_m_per_ns(&self) -> f64 {
        C_M_PER_NS / self.eps_r.sqrt()
    }
}

/// The ground under the track: flat layers, top first, with cylinders buried in them.
#[derive(Debug, Clone, PartialEq)]
pub struct Ground {
    /// Layers from the surface down; at least one.
    pub layers: Vec<Layer>,
    /// What is buried.
    pub cylinders: Vec<Cylinder>,
}

impl Ground {
    /// Uniform ground of permittivity `eps_r`.
    pub fn uniform(eps_r: f64, attenuation_per_m: f64, cylinders: Vec<Cylinder>) -> Self {
        Self {
            layers: vec![Layer {
                thickness_m: f64::INFINITY,
                eps_r,
                attenuation_per_m,
            }],
            cylinders,
        }
    }

    /// The layers' (top depth, bottom depth, layer), the last one open below.
    fn spans(&self) -> impl Iterator<Item = (f64, f64, &Layer)> {
        let last = self.layers.len().saturating_sub(1);
        self.layers
            .iter()
            .enumerate()
            .scan(0.0, move |top, (i, l)| {
                let bottom = if i == last {
                    f64::INFINITY
                } else {
                    *top + l.thickness_m
                };
                let span = (*top, bottom, l);
                *top = bottom;
                Some(span)
            })
    }

    /// Travel time (ns) and attenuation factor of a straight ray from the surface point `p`
    /// to the point `q` below it: each layer takes its share of the ray by depth.
    fn ray(&self, p: Vector3<f64>, q: Vector3<f64>) -> (f64, f64) {
        let length = (q - p).norm();
        let depth = (q.z - p.z).max(1e-12);
        self.spans().fold((0.0, 1.0), |(t, a), (top, bottom, l)| {
            let inside = (bottom.min(q.z) - top.max(p.z)).max(0.0) / depth * length;
            (
                t + inside / l.velocity_m_per_ns(),
                a * (-l.attenuation_per_m * inside).exp(),
            )
        })
    }

    /// The product of `1 - R²` over the interfaces above `depth`, each crossed twice.
    fn transmission(&self, depth: f64) -> f64 {
        let spans: Vec<_> = self.spans().collect();
        spans
            .windows(2)
            .filter(|w| w[0].1 < depth)
            .map(|w| 1.0 - reflection(w[0].2, w[1].2).powi(2))
            .product()
    }
}

/// The reflection coefficient going from layer `a` into layer `b` (normal incidence).
fn reflection(a: &Layer, b: &Layer) -> f64 {
    let (na, nb) = (a.eps_r.sqrt(), b.eps_r.sqrt());
    (na - nb) / (na + nb)
}

/// The antenna and the recorder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Antenna {
    /// Centre frequency, MHz.
    pub centre_mhz: f64,
    /// Transmitter–receiver separation along track, m.
    pub offset_m: f64,
    /// Samples per trace.
    pub samples: usize,
    /// Sample interval, ns.
    pub dt_ns: f64,
    /// Time of sample 0 before the source's peak, ns.
    pub time_zero_ns: f64,
}

/// A Ricker wavelet of `f_mhz` at time `t_ns` from its peak.
pub fn ricker(t_ns: f64, f_mhz: f64) -> f64 {
    let a = (std::f64::consts::PI * f_mhz * 1e-3 * t_ns).powi(2);
    (1.0 - 2.0 * a) * (-a).exp()
}

/// Amplitude scale of reflections beside the direct wave's 1.
const REFLECTION_SCALE: f64 = 0.05;

impl Antenna {
    /// The trace with the antenna's midpoint at (x, y), travelling along +x.
    pub fn trace(&self, ground: &Ground, x_m: f64, y_m: f64) -> Vec<f64> {
        let tx = Vector3::new(x_m - self.offset_m / 2.0, y_m, 0.0);
        let rx = Vector3::new(x_m + self.offset_m / 2.0, y_m, 0.0);
        let surface = ground.layers[0].velocity_m_per_ns();
        // (time from the source's peak, amplitude) of every arrival.
        let mut arrivals = vec![
            (self.offset_m / C_M_PER_NS, 1.0),
            (self.offset_m / surface, 0.6),
        ];
        let mut reflect = |point: Vector3<f64>, coefficient: f64| {
            let ((t1, a1), (t2, a2)) = (ground.ray(tx, point), ground.ray(rx, point));
            let (r1, r2) = ((point - tx).norm(), (point - rx).norm());
            let footprint = (point.z / r1).powi(2) * (point.z / r2).powi(2);
            let amplitude = coefficient * ground.transmission(point.z) * a1 * a2 * footprint
                / (r1 * r2).sqrt().sqrt();
            arrivals.push((t1 + t2, REFLECTION_SCALE * amplitude));
        };
        let spans: Vec<_> = ground.spans().collect();
        for w in spans.windows(2) {
            reflect(Vector3::new(x_m, y_m, w[0].1), reflection(w[0].2, w[1].2));
        }
        for c in &ground.cylinders {
            reflect(c.specular(tx, rx), c.reflection);
        }
        (0..self.samples)
            .map(|i| {
                let t = i as f64 * self.dt_ns - self.time_zero_ns;
                arrivals
                    .iter()
                    .map(|&(delay, a)| a * ricker(t - delay, self.centre_mhz))
                    .sum()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bar(x: f64, y: f64) -> Cylinder {
        Cylinder {
            from_m: (x, y - 1.0),
            to_m: (x, y + 1.0),
            depth_m: 0.06,
            radius_m: 0.008,
            reflection: -1.0,
        }
    }

    fn rebar(x: f64, y: f64) -> Ground {
        Ground::uniform(6.5, 0.0, vec![bar(x, y)])
    }

    const ANTENNA: Antenna = Antenna {
        centre_mhz: 500.0,
        offset_m: 0.1,
        samples: 400,
        dt_ns: 0.01,
        time_zero_ns: 2.0,
    };

    /// Time of the deepest trough after the direct and ground waves, ns from sample 0.
    fn reflection_time(trace: &[f64], without: &[f64]) -> f64 {
        let (i, _) = trace
            .iter()
            .zip(without)
            .map(|(a, b)| a - b)
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        i as f64 * ANTENNA.dt_ns
    }

    #[test]
    fn a_rebar_arrives_at_its_straight_ray_time_along_a_hyperbola() {
        let empty = Ground::uniform(6.5, 0.0, vec![]);
        let v = empty.layers[0].velocity_m_per_ns();
        assert!((v - 0.1176).abs() < 1e-3);
        let direct = ANTENNA.trace(&empty, 0.0, 0.0);
        for dx in [0.0, 0.05, 0.1] {
            let t = reflection_time(&ANTENNA.trace(&rebar(dx, 0.0), 0.0, 0.0), &direct)
                - ANTENNA.time_zero_ns;
            // The shortest path via the bar's circular section, by brute force.
            let via = |phi: f64| {
                let p = (dx + 0.008 * phi.sin(), 0.06 - 0.008 * phi.cos());
                ((p.0 + 0.05).powi(2) + p.1 * p.1).sqrt()
                    + ((p.0 - 0.05).powi(2) + p.1 * p.1).sqrt()
            };
            let shortest = (-1500..=1500)
                .map(|i| via(i as f64 * 1e-3))
                .fold(f64::INFINITY, f64::min);
            let want = shortest / v;
            assert!((t - want).abs() < 0.02, "{dx} m: {t:.3} vs {want:.3} ns");
        }
    }

    #[test]
    fn a_revisit_with_a_lateral_offset_sees_the_target_weaker_and_later() {
        let direct = ANTENNA.trace(&Ground::uniform(6.5, 0.0, vec![]), 0.0, 0.0);
        // A pipe along the track seen from 10 cm aside.
        let along = |y: f64| {
            let pipe = Cylinder {
                from_m: (-1.0, y),
                to_m: (1.0, y),
                depth_m: 0.06,
                radius_m: 0.008,
                reflection: -1.0,
            };
            Ground::uniform(6.5, 0.0, vec![pipe])
        };
        let above = ANTENNA.trace(&along(0.0), 0.0, 0.0);
        let aside = ANTENNA.trace(&along(0.1), 0.0, 0.0);
        let strength = |t: &[f64]| {
            t.iter()
                .zip(&direct)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        assert!(strength(&aside) < 0.5 * strength(&above));
        assert!(reflection_time(&aside, &direct) > reflection_time(&above, &direct));
    }

    #[test]
    fn an_interface_reflects_at_its_two_way_time_through_the_layers_above() {
        let concrete = Layer {
            thickness_m: 0.2,
            eps_r: 6.5,
            attenuation_per_m: 0.0,
        };
        let base = Layer {
            thickness_m: 0.15,
            eps_r: 8.0,
            attenuation_per_m: 0.0,
        };
        let subgrade = Layer {
            thickness_m: f64::INFINITY,
            eps_r: 12.0,
            attenuation_per_m: 0.0,
        };
        let one = Ground {
            layers: vec![concrete, base],
            cylinders: vec![],
        };
        let two = Ground {
            layers: vec![concrete, base, subgrade],
            cylinders: vec![],
        };
        let antenna = Antenna {
            samples: 1200,
            ..ANTENNA
        };
        let a = antenna.trace(&one, 0.0, 0.0);
        let b = antenna.trace(&two, 0.0, 0.0);
        // The second interface (0.35 m) adds one arrival; find it in the difference.
        let t = reflection_time(&b, &a) - ANTENNA.time_zero_ns;
        // Each leg: 5 cm across, 0.35 m down; the layers share the ray by depth.
        let leg = (0.05f64.powi(2) + 0.35f64.powi(2)).sqrt();
        let want = 2.0
            * leg
            * (0.2 / 0.35 / concrete.velocity_m_per_ns() + 0.15 / 0.35 / base.velocity_m_per_ns());
        assert!((t - want).abs() < 0.02, "{t:.3} vs {want:.3} ns");
        // Into slower ground the coefficient is negative, into faster ground positive.
        assert!(reflection(&base, &subgrade) < 0.0 && reflection(&subgrade, &base) > 0.0);
    }

    #[test]
    fn the_ricker_wavelet_peaks_at_zero_and_has_no_mean() {
        assert_eq!(ricker(0.0, 500.0), 1.0);
        let area: f64 = (-400..400)
            .map(|i| ricker(i as f64 * 0.01, 500.0) * 0.01)
            .sum();
        assert!(area.abs() < 1e-6);
    }
}
