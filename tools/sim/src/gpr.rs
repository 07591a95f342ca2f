//! The GPR forward model: a ground-coupled antenna pair moving over a [`Scene`].
//!
//! Each arrival is a Ricker wavelet at the antenna's centre frequency, delayed by its
//! two-way travel time and scaled by its reflection coefficient, the transmission losses
//! through the interfaces above it, attenuation `exp(-α r)` in each layer crossed,
//! geometric spreading (`1/r` for an interface, `1/r^1.5` for a cylinder, `1/r²` for a
//! sphere) and the antennas' footprint (a cos θ pattern about the vertical for each), so
//! a revisit with a lateral offset sees the same objects weaker or not at all. Paths are
//! straight rays through the layers below the antenna's midpoint, taken as locally flat:
//! transmitter → reflection point → receiver, the reflection point being where the path is
//! shortest (Fermat) on a target, or the midpoint's foot on an interface. The direct air
//! and ground waves lead every trace.
//!
//! [`Conditions`] are what change from pass to pass and trace to trace: gain and its drift,
//! moisture (permittivity, so velocity), noise, antenna ringing, wow and time-zero jitter.
//! [`Antenna::noggin`] records like the rig's Noggin 500; [`to_noggin_raw`] scales a trace to
//! its int16 samples.

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::scene::{Cylinder, Medium, Plate, Scene, Sphere, Target};

/// Speed of light, m/ns.
pub const C_M_PER_NS: f64 = 0.299_792_458;

/// Amplitude of reflections at the reference distance beside the direct wave's 1.
const REFLECTION_SCALE: f64 = 0.2;
/// The reference distance of the spreading laws, m.
const REFERENCE_M: f64 = 0.1;
/// How much of the wave the antenna's shield lets out upward.
const SHIELD_LEAK: f64 = 0.05;
/// Targets farther than this from the midpoint, horizontally, are not seen, m.
const FOOTPRINT_REACH_M: f64 = 1.0;
/// Ground-wave amplitude beside the direct air wave's.
const GROUND_WAVE: f64 = 0.6;

/// The antenna and the recorder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Antenna {
    /// Centre frequency, MHz.
    pub centre_mhz: f64,
    /// Transmitter–receiver separation along the direction of travel, m.
    pub offset_m: f64,
    /// Samples per trace.
    pub samples: usize,
    /// Sample interval, ns.
    pub dt_ns: f64,
    /// Time of sample 0 before the source's peak, ns.
    pub time_zero_ns: f64,
    /// The wavelet.
    pub wavelet: Wavelet,
}

/// Where the antenna is: its midpoint and the direction of travel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AntennaPose {
    /// Midpoint x, m.
    pub x_m: f64,
    /// Midpoint y, m.
    pub y_m: f64,
    /// Heading of the transmitter → receiver axis, rad from +x.
    pub heading_rad: f64,
}

/// What changes between passes over the same ground and from trace to trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Conditions {
    /// Receiver gain at the start.
    pub gain: f64,
    /// Relative gain change per second (the electronics warm up).
    pub gain_drift_per_s: f64,
    /// Permittivity scale of every medium (moisture: above 1 is wetter, slower).
    pub eps_scale: f64,
    /// White noise, standard deviation beside the direct wave's 1.
    pub noise: f64,
    /// Standard deviation of the trace-to-trace time-zero jitter, ns.
    pub time_zero_jitter_ns: f64,
    /// Amplitude of the wow: the slow transient a dewow removes.
    pub wow: f64,
    /// When the wow peaks, ns after time zero.
    pub wow_peak_ns: f64,
    /// Amplitude of the antenna's ringing after the direct wave.
    pub ringing: f64,
    /// Ringing frequency, MHz.
    pub ringing_mhz: f64,
    /// Ringing decay time, ns.
    pub ringing_decay_ns: f64,
}

impl Conditions {
    /// Conditions of one pass (a sequence), drawn as a day on site varies.
    pub fn draw(rng: &mut ChaCha8Rng) -> Self {
        Self {
            gain: rng.random_range(0.85..1.15),
            gain_drift_per_s: rng.random_range(-5e-4..5e-4),
            eps_scale: rng.random_range(0.97..1.05),
            noise: rng.random_range(0.0005..0.0015),
            time_zero_jitter_ns: rng.random_range(0.01..0.04),
            wow: rng.random_range(0.05..0.2),
            wow_peak_ns: rng.random_range(8.0..20.0),
            ringing: rng.random_range(0.01..0.04),
            ringing_mhz: rng.random_range(420.0..600.0),
            ringing_decay_ns: rng.random_range(3.0..8.0),
        }
    }
}

/// A Ricker wavelet of `f_mhz` at time `t_ns` from its peak.
pub fn ricker(t_ns: f64, f_mhz: f64) -> f64 {
    let a = (std::f64::consts::PI * f_mhz * 1e-3 * t_ns).powi(2);
    (1.0 - 2.0 * a) * (-a).exp()
}

/// The wavelet every arrival has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Wavelet {
    /// A Ricker: a real antenna radiating into 3-D.
    Ricker,
    /// The Ricker's half-integral, `1/√π ∫ s(t − τ)/√τ dτ`: the far field of a line source
    /// in a 2-D simulation such as gprMax's TMz runs, a 45° phase lag.
    LineSource,
}

impl Wavelet {
    /// The wavelet of `f_mhz` at `t_ns` from the source's peak.
    pub fn at(self, t_ns: f64, f_mhz: f64) -> f64 {
        match self {
            Wavelet::Ricker => ricker(t_ns, f_mhz),
            Wavelet::LineSource => {
                // τ = u² takes the singularity out: 2/√π ∫ s(t − u²) du, by Simpson's rule
                // over the τ where the Ricker lives (|t − τ| below 1.4 periods).
                let r = 1400.0 / f_mhz;
                if t_ns <= -r {
                    return 0.0;
                }
                let (u0, u1) = ((t_ns - r).max(0.0).sqrt(), (t_ns + r).sqrt());
                let n = 200;
                let h = (u1 - u0) / n as f64;
                let sum: f64 = (0..=n)
                    .map(|i| {
                        let w = match i {
                            0 => 1.0,
                            _ if i == n => 1.0,
                            _ if i % 2 == 1 => 4.0,
                            _ => 2.0,
                        };
                        let u = u0 + i as f64 * h;
                        w * ricker(t_ns - u * u, f_mhz)
                    })
                    .sum();
                2.0 / std::f64::consts::PI.sqrt() * sum * h / 3.0
            }
        }
    }

    /// How long before and after its peak the wavelet lasts, ns (below 1e-3 beyond).
    fn reach_ns(self, f_mhz: f64) -> (f64, f64) {
        match self {
            Wavelet::Ricker => (1400.0 / f_mhz, 1400.0 / f_mhz),
            Wavelet::LineSource => (1400.0 / f_mhz, 3000.0 / f_mhz),
        }
    }
}

/// The Noggin's full scale, mV: raw = mV / 50 · 32767.
pub const NOGGIN_FULL_SCALE_MV: f64 = 50.0;
/// The direct wave's peak as the Noggin records it, mV.
pub const DIRECT_WAVE_MV: f64 = 25.0;

/// A trace (direct wave = 1) as the Noggin's int16 samples, clipped at full scale.
pub fn to_noggin_raw(trace: &[f64]) -> Vec<i16> {
    trace
        .iter()
        .map(|&a| {
            let raw = (a * DIRECT_WAVE_MV / NOGGIN_FULL_SCALE_MV * 32767.0).round();
            raw.clamp(-32767.0, 32767.0) as i16
        })
        .collect()
}

/// The layers below one midpoint, taken as flat there, with the pass's moisture.
struct Column {
    /// Interface depths, top first.
    depths_m: Vec<f64>,
    /// Media, one more than the depths.
    media: Vec<Medium>,
}

impl Column {
    fn new(scene: &Scene, x_m: f64, y_m: f64, eps_scale: f64) -> Self {
        Self {
            depths_m: scene.depths_at(x_m, y_m),
            media: scene.media.iter().map(|m| m.wetted(eps_scale)).collect(),
        }
    }

    /// Each layer's (top, bottom, medium), the last open below.
    fn spans(&self) -> impl Iterator<Item = (f64, f64, &Medium)> {
        self.media.iter().enumerate().map(|(i, m)| {
            let top = if i == 0 { 0.0 } else { self.depths_m[i - 1] };
            let bottom = self.depths_m.get(i).copied().unwrap_or(f64::INFINITY);
            (top, bottom, m)
        })
    }

    /// Travel time (ns) and attenuation of a straight ray from the surface point `p` to
    /// `q`: each layer takes its share by depth; above the ground the ray is in air.
    fn ray(&self, p: Vector3<f64>, q: Vector3<f64>) -> (f64, f64) {
        let length = (q - p).norm();
        if q.z <= 0.0 {
            return (length / C_M_PER_NS, 1.0);
        }
        let depth = q.z.max(1e-12);
        self.spans().fold((0.0, 1.0), |(t, a), (top, bottom, m)| {
            let inside = (bottom.min(q.z) - top).max(0.0) / depth * length;
            (
                t + inside / m.velocity_m_per_ns(),
                a * (-m.attenuation_per_m() * inside).exp(),
            )
        })
    }

    /// The product of `1 - R²` over the interfaces above `depth`, each crossed twice.
    fn transmission(&self, depth: f64) -> f64 {
        self.depths_m
            .iter()
            .enumerate()
            .take_while(|(_, &d)| d < depth)
            .map(|(i, _)| 1.0 - reflection(&self.media[i], &self.media[i + 1]).powi(2))
            .product()
    }
}

/// The reflection coefficient going from medium `a` into medium `b` (normal incidence).
pub fn reflection(a: &Medium, b: &Medium) -> f64 {
    let (na, nb) = (a.eps_r.sqrt(), b.eps_r.sqrt());
    (na - nb) / (na + nb)
}

impl Cylinder {
    /// The point `φ` radians round the cylinder from the side that faces `p`, in the
    /// cross-section through the axis point nearest to `p`; and that axis point.
    fn surface_point(&self, p: Vector3<f64>, phi: f64) -> (Vector3<f64>, Vector3<f64>) {
        let a = Vector3::from(self.from_m);
        let ab = Vector3::from(self.to_m) - a;
        let w = (p - a).dot(&ab) / ab.norm_squared().max(f64::MIN_POSITIVE);
        let axis = a + ab * w.clamp(0.0, 1.0);
        let along = ab.try_normalize(1e-12).unwrap_or_else(Vector3::x);
        let to_p = p - axis;
        let facing = (to_p - along * to_p.dot(&along))
            .try_normalize(1e-12)
            .unwrap_or_else(|| -Vector3::z());
        let side = along.cross(&facing);
        (
            axis + (facing * phi.cos() + side * phi.sin()) * self.radius_m,
            axis,
        )
    }

    /// The specular point for a transmitter and a receiver: the surface point where the
    /// path `tx → P → rx` is shortest (Fermat), by golden-section search round the face.
    fn specular(&self, tx: Vector3<f64>, rx: Vector3<f64>) -> Vector3<f64> {
        let mid = (tx + rx) / 2.0;
        let path = |phi: f64| {
            let p = self.surface_point(mid, phi).0;
            (p - tx).norm() + (p - rx).norm()
        };
        let ratio = (5f64.sqrt() - 1.0) / 2.0;
        let (mut lo, mut hi) = (-1.5, 1.5);
        for _ in 0..40 {
            let (m1, m2) = (hi - ratio * (hi - lo), lo + ratio * (hi - lo));
            if path(m1) < path(m2) {
                hi = m2;
            } else {
                lo = m1;
            }
        }
        self.surface_point(mid, (lo + hi) / 2.0).0
    }
}

impl Plate {
    /// The point of the face below `p`, or the nearest point of its rim (where it
    /// diffracts) when `p` is not over it; and how far `p` is inside the rim (negative
    /// outside), m.
    fn specular(&self, p: Vector3<f64>) -> (Vector3<f64>, f64) {
        let [x0, x1, y0, y1] = self.extent_m;
        let (x, y) = (p.x.clamp(x0, x1), p.y.clamp(y0, y1));
        let inside = (p.x - x0).min(x1 - p.x).min(p.y - y0).min(y1 - p.y);
        let outside = (x - p.x).hypot(y - p.y);
        let signed = if inside >= 0.0 { inside } else { -outside };
        (Vector3::new(x, y, self.depth_m), signed)
    }
}

impl Sphere {
    /// The surface point facing `p`, where the path via the sphere is near its shortest.
    fn specular(&self, p: Vector3<f64>) -> Vector3<f64> {
        let c = Vector3::from(self.centre_m);
        c + (p - c)
            .try_normalize(1e-12)
            .unwrap_or_else(|| -Vector3::z())
            * self.radius_m
    }
}

/// Horizontal distance between two points, m.
fn horizontal(a: Vector3<f64>, b: Vector3<f64>) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

impl Antenna {
    /// The rig's Noggin 500: 0.18 m separation, 201 samples of 0.2 ns (a 40 ns window),
    /// time zero 2 ns into the trace.
    pub const fn noggin() -> Self {
        Self {
            centre_mhz: 500.0,
            offset_m: 0.18,
            samples: 201,
            dt_ns: 0.2,
            time_zero_ns: 2.0,
            wavelet: Wavelet::Ricker,
        }
    }

    /// The arrivals (time after the source's peak in ns, amplitude) at `pose`, `time_s`
    /// into the pass: the direct waves, then every interface and target in reach.
    pub fn arrivals(
        &self,
        scene: &Scene,
        pose: AntennaPose,
        time_s: f64,
        eps_scale: f64,
    ) -> Vec<(f64, f64)> {
        let half = Vector3::new(pose.heading_rad.cos(), pose.heading_rad.sin(), 0.0)
            * (self.offset_m / 2.0);
        let mid = Vector3::new(pose.x_m, pose.y_m, 0.0);
        let (tx, rx) = (mid - half, mid + half);
        let column = Column::new(scene, pose.x_m, pose.y_m, eps_scale);
        let surface = column.media[0].velocity_m_per_ns();
        let mut arrivals = vec![
            (self.offset_m / C_M_PER_NS, 1.0),
            (self.offset_m / surface, GROUND_WAVE),
        ];
        // `power`: the spreading law's exponent.
        let mut reflect = |point: Vector3<f64>, coefficient: f64, power: f64| {
            let ((t1, a1), (t2, a2)) = (column.ray(tx, point), column.ray(rx, point));
            let (r1, r2) = ((point - tx).norm(), (point - rx).norm());
            let r = ((r1 + r2) / 2.0).max(REFERENCE_M / 2.0);
            let spreading = (REFERENCE_M / r).powf(power);
            let pattern = if point.z > 0.0 {
                (point.z / r1) * (point.z / r2) * column.transmission(point.z)
            } else {
                SHIELD_LEAK
            };
            let amplitude = REFLECTION_SCALE * coefficient * a1 * a2 * spreading * pattern;
            arrivals.push((t1 + t2, amplitude));
        };
        for (i, &depth) in column.depths_m.iter().enumerate() {
            let r = reflection(&column.media[i], &column.media[i + 1]);
            reflect(Vector3::new(pose.x_m, pose.y_m, depth), r, 1.0);
        }
        for target in &scene.targets {
            match target {
                Target::Cylinder(c) => {
                    let (_, axis) = c.surface_point(mid, 0.0);
                    if horizontal(axis, mid) - c.radius_m < FOOTPRINT_REACH_M {
                        reflect(c.specular(tx, rx), c.reflection, 1.5);
                    }
                }
                Target::Sphere(s) => {
                    let p = s.specular(mid);
                    if horizontal(p, mid) < FOOTPRINT_REACH_M {
                        // Small scatterers return in proportion to their size.
                        let size = (s.radius_m / REFERENCE_M).sqrt();
                        reflect(p, s.reflection * size, 2.0);
                    }
                }
                Target::Plate(plate) => {
                    let (p, inside_m) = plate.specular(mid);
                    if horizontal(p, mid) < FOOTPRINT_REACH_M {
                        // Over the face it is a mirror, off it its rim diffracts with half
                        // the mirror's amplitude at the edge; the change is spread over
                        // the first Fresnel zone, √(λ·depth/2).
                        let wavelength_m =
                            column.media[0].velocity_m_per_ns() * 1e3 / self.centre_mhz;
                        let fresnel_m = (wavelength_m * plate.depth_m / 2.0).sqrt();
                        let share = if inside_m >= 0.0 {
                            1.0 - 0.5 * (-inside_m / fresnel_m).exp()
                        } else {
                            0.5
                        };
                        reflect(p, share * plate.reflection, 1.0);
                    }
                }
            }
        }
        for a in &scene.above_ground {
            if (a.present_s.0..a.present_s.1).contains(&time_s) {
                reflect(a.target.specular(tx, rx), a.target.reflection, 1.5);
            }
        }
        arrivals
    }

    /// Sums the wavelets of `arrivals`, shifted by `shift_ns`, onto the trace's samples.
    pub fn synthesize(&self, arrivals: &[(f64, f64)], shift_ns: f64) -> Vec<f64> {
        let mut trace = vec![0.0; self.samples];
        let (before_ns, after_ns) = self.wavelet.reach_ns(self.centre_mhz);
        for &(delay, amplitude) in arrivals {
            let centre = (delay + shift_ns + self.time_zero_ns) / self.dt_ns;
            let lo = ((centre - before_ns / self.dt_ns).floor().max(0.0)) as usize;
            let hi = ((centre + after_ns / self.dt_ns).ceil().max(0.0) as usize).min(self.samples);
            for (i, sample) in trace.iter_mut().enumerate().take(hi).skip(lo) {
                let t = (i as f64 - centre) * self.dt_ns;
                *sample += amplitude * self.wavelet.at(t, self.centre_mhz);
            }
        }
        trace
    }

    /// The physics alone at `pose`: no noise, no drift, no artefacts.
    pub fn clean_trace(&self, scene: &Scene, pose: AntennaPose) -> Vec<f64> {
        self.synthesize(&self.arrivals(scene, pose, 0.0, 1.0), 0.0)
    }

    /// The trace recorded at `pose`, `time_s` into a pass under `conditions`: the physics,
    /// with ringing, wow, gain, time-zero jitter and noise.
    pub fn trace(
        &self,
        scene: &Scene,
        pose: AntennaPose,
        time_s: f64,
        conditions: &Conditions,
        rng: &mut ChaCha8Rng,
    ) -> Vec<f64> {
        let c = conditions;
        let jitter =
            Normal::new(0.0, c.time_zero_jitter_ns.max(0.0)).map_or(0.0, |d| d.sample(rng));
        let arrivals = self.arrivals(scene, pose, time_s, c.eps_scale);
        let mut trace = self.synthesize(&arrivals, jitter);
        let direct_ns = self.offset_m / C_M_PER_NS;
        let wow = c.wow * rng.random_range(0.97..1.03);
        let gain = c.gain * (1.0 + c.gain_drift_per_s * time_s);
        let noise = Normal::new(0.0, c.noise.max(0.0)).ok();
        for (i, sample) in trace.iter_mut().enumerate() {
            let t = i as f64 * self.dt_ns - self.time_zero_ns - jitter;
            let after = t - direct_ns;
            let ringing = if after > 0.0 {
                // The onset is smooth: the ringing builds up over the first half period.
                let onset = 1.0 - (-after * c.ringing_mhz * 2e-3).exp();
                c.ringing
                    * onset
                    * (-after / c.ringing_decay_ns).exp()
                    * (std::f64::consts::TAU * c.ringing_mhz * 1e-3 * after).sin()
            } else {
                0.0
            };
            let wow = if t > 0.0 {
                let u = t / c.wow_peak_ns;
                wow * u * (1.0 - u).exp()
            } else {
                0.0
            };
            let n = noise.map_or(0.0, |d| d.sample(rng));
            *sample = gain * (*sample + ringing) + wow + n;
        }
        trace
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Interface, Medium};

    const CONCRETE: Medium = Medium {
        eps_r: 6.5,
        conductivity_s_per_m: 0.0,
    };
    const BOUNDS: [f64; 4] = [-1.0, 1.0, -1.0, 1.0];

    fn bar(x: f64, y: f64, depth: f64) -> Target {
        Target::Cylinder(Cylinder {
            from_m: [x, y - 1.0, depth],
            to_m: [x, y + 1.0, depth],
            radius_m: 0.008,
            reflection: -1.0,
        })
    }

    const ANTENNA: Antenna = Antenna {
        centre_mhz: 500.0,
        offset_m: 0.1,
        samples: 400,
        dt_ns: 0.01,
        time_zero_ns: 2.0,
        wavelet: Wavelet::Ricker,
    };

    fn at(x_m: f64, y_m: f64) -> AntennaPose {
        AntennaPose {
            x_m,
            y_m,
            heading_rad: 0.0,
        }
    }

    /// Time of the deepest trough of `trace - without`, ns from sample 0.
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
        let empty = Scene::uniform(CONCRETE, vec![], BOUNDS);
        let v = CONCRETE.velocity_m_per_ns();
        assert!((v - 0.1176).abs() < 1e-3);
        let direct = ANTENNA.clean_trace(&empty, at(0.0, 0.0));
        for dx in [0.0, 0.05, 0.1] {
            let scene = Scene::uniform(CONCRETE, vec![bar(dx, 0.0, 0.06)], BOUNDS);
            let t = reflection_time(&ANTENNA.clean_trace(&scene, at(0.0, 0.0)), &direct)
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
        let direct = ANTENNA.clean_trace(&Scene::uniform(CONCRETE, vec![], BOUNDS), at(0.0, 0.0));
        // A pipe along the track seen from above, then from 10 cm aside.
        let pipe = Target::Cylinder(Cylinder {
            from_m: [-1.0, 0.0, 0.06],
            to_m: [1.0, 0.0, 0.06],
            radius_m: 0.008,
            reflection: -1.0,
        });
        let scene = Scene::uniform(CONCRETE, vec![pipe], BOUNDS);
        let above = ANTENNA.clean_trace(&scene, at(0.0, 0.0));
        let aside = ANTENNA.clean_trace(&scene, at(0.0, 0.1));
        let strength = |t: &[f64]| {
            t.iter()
                .zip(&direct)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        assert!(strength(&aside) < 0.5 * strength(&above));
        assert!(reflection_time(&aside, &direct) > reflection_time(&above, &direct));
        // Far aside, nothing.
        assert_eq!(strength(&ANTENNA.clean_trace(&scene, at(0.0, 1.5))), 0.0);
    }

    #[test]
    fn an_interface_reflects_at_its_two_way_time_through_the_layers_above() {
        let base = Medium {
            eps_r: 8.0,
            conductivity_s_per_m: 0.0,
        };
        let subgrade = Medium {
            eps_r: 12.0,
            conductivity_s_per_m: 0.0,
        };
        let layered = |media: Vec<Medium>, depths: &[f64]| Scene {
            media,
            interfaces: depths.iter().map(|&d| Interface::flat(d)).collect(),
            targets: vec![],
            above_ground: vec![],
            bounds_m: BOUNDS,
        };
        let one = layered(vec![CONCRETE, base], &[0.2]);
        let two = layered(vec![CONCRETE, base, subgrade], &[0.2, 0.35]);
        let antenna = Antenna {
            samples: 1200,
            ..ANTENNA
        };
        let a = antenna.clean_trace(&one, at(0.0, 0.0));
        let b = antenna.clean_trace(&two, at(0.0, 0.0));
        // The second interface (0.35 m) adds one arrival; find it in the difference.
        let t = reflection_time(&b, &a) - ANTENNA.time_zero_ns;
        // Each leg: 5 cm across, 0.35 m down; the layers share the ray by depth.
        let leg = (0.05f64.powi(2) + 0.35f64.powi(2)).sqrt();
        let want = 2.0
            * leg
            * (0.2 / 0.35 / CONCRETE.velocity_m_per_ns() + 0.15 / 0.35 / base.velocity_m_per_ns());
        assert!((t - want).abs() < 0.02, "{t:.3} vs {want:.3} ns");
        // Into slower ground the coefficient is negative, into faster ground positive.
        assert!(reflection(&base, &subgrade) < 0.0 && reflection(&subgrade, &base) > 0.0);
    }

    #[test]
    fn moisture_delays_reflections_and_the_noggin_clips_at_full_scale() {
        let scene = Scene::uniform(CONCRETE, vec![bar(0.0, 0.0, 0.2)], BOUNDS);
        let dry = ANTENNA.arrivals(&scene, at(0.0, 0.0), 0.0, 1.0);
        let wet = ANTENNA.arrivals(&scene, at(0.0, 0.0), 0.0, 1.1);
        assert_eq!(dry[0], wet[0], "the air wave does not care");
        assert!((wet[2].0 / dry[2].0 - 1.1f64.sqrt()).abs() < 1e-9);
        let raw = to_noggin_raw(&[1.0, -3.0, 0.001]);
        assert_eq!(raw, [16384, -32767, 16]);
    }

    #[test]
    fn the_ricker_wavelet_peaks_at_zero_and_has_no_mean() {
        assert_eq!(ricker(0.0, 500.0), 1.0);
        let area: f64 = (-400..400)
            .map(|i| ricker(i as f64 * 0.01, 500.0) * 0.01)
            .sum();
        assert!(area.abs() < 1e-6);
    }

    #[test]
    fn a_line_source_lags_the_ricker_by_an_eighth_of_a_period() {
        // The half-integral of e^{iωt} is e^{iωt}/√(iω): |ω|^-½ and a 45° lag. Check
        // on the Ricker's spectral peak with a cosine-weighted projection.
        let f_mhz = 500.0;
        let (mut re, mut im) = (0.0, 0.0);
        let (mut re0, mut im0) = (0.0, 0.0);
        let w = std::f64::consts::TAU * f_mhz * 1e-3;
        for i in -600..1200 {
            let t = i as f64 * 0.01;
            let (s, s0) = (Wavelet::LineSource.at(t, f_mhz), ricker(t, f_mhz));
            re += s * (w * t).cos();
            im += s * (w * t).sin();
            re0 += s0 * (w * t).cos();
            im0 += s0 * (w * t).sin();
        }
        let lag = im.atan2(re) - im0.atan2(re0);
        assert!((lag - std::f64::consts::FRAC_PI_4).abs() < 0.02, "{lag}");
        let gain = re.hypot(im) / re0.hypot(im0);
        assert!((gain - 1.0 / w.sqrt()).abs() < 0.01 / w.sqrt(), "{gain}");
    }
}
