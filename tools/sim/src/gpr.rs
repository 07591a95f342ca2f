//! The GPR forward model, first part: a ground-coupled antenna pair over buried cylinders
//! (rebar, pipes, conduits) in a homogeneous medium, with the direct air and ground waves.
//!
//! Each arrival is a Ricker wavelet at the antenna's centre frequency, delayed by its
//! travel time and scaled by a reflection coefficient, geometric spreading (1/√r for a
//! cylinder, as in 2-D), attenuation `exp(-α r)` and the antenna's footprint (a cos²
//! pattern about the vertical). Travel paths are straight rays: transmitter → nearest point
//! of the cylinder's surface → receiver.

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
    /// Reflection coefficient at its surface (metal: −1; an air-filled pipe in concrete: +0.4).
    pub reflection: f64,
}

impl Cylinder {
    /// Distance from `p` (x, y, z; z down) to the cylinder's surface.
    fn distance(&self, p: Vector3<f64>) -> f64 {
        let a = Vector3::new(self.from_m.0, self.from_m.1, self.depth_m);
        let b = Vector3::new(self.to_m.0, self.to_m.1, self.depth_m);
        let ab = b - a;
        let w = (p - a).dot(&ab) / ab.norm_squared().max(f64::MIN_POSITIVE);
        let nearest = a + ab * w.clamp(0.0, 1.0);
        ((p - nearest).norm() - self.radius_m).max(1e-6)
    }
}

/// The ground the antenna sits on: one medium, with cylinders in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Medium {
    /// Relative permittivity.
    pub eps_r: f64,
    /// Attenuation, 1/m.
    pub attenuation_per_m: f64,
    /// What is buried.
    pub cylinders: Vec<Cylinder>,
}

impl Medium {
    /// Wave speed in the medium, m/ns.
    pub fn velocity_m_per_ns(&self) -> f64 {
        C_M_PER_NS / self.eps_r.sqrt()
    }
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

impl Antenna {
    /// The trace with the antenna's midpoint at (x, y), travelling along +x.
    pub fn trace(&self, medium: &Medium, x_m: f64, y_m: f64) -> Vec<f64> {
        let v = medium.velocity_m_per_ns();
        let tx = Vector3::new(x_m - self.offset_m / 2.0, y_m, 0.0);
        let rx = Vector3::new(x_m + self.offset_m / 2.0, y_m, 0.0);
        // (time from the source's peak, amplitude) of every arrival.
        let mut arrivals = vec![(self.offset_m / C_M_PER_NS, 1.0), (self.offset_m / v, 0.6)];
        for c in &medium.cylinders {
            let (r_tx, r_rx) = (c.distance(tx), c.distance(rx));
            let path = r_tx + r_rx;
            // Obliquity of each leg: depth of the reflection point over the leg's length.
            let depth = (c.depth_m - c.radius_m).max(1e-6);
            let footprint = (depth / r_tx.max(depth)).powi(2) * (depth / r_rx.max(depth)).powi(2);
            let amplitude = c.reflection * footprint * (-medium.attenuation_per_m * path).exp()
                / (r_tx * r_rx).sqrt().sqrt();
            arrivals.push((path / v, 0.05 * amplitude));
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

    fn rebar(x: f64, y: f64) -> Medium {
        Medium {
            eps_r: 6.5,
            attenuation_per_m: 0.0,
            cylinders: vec![Cylinder {
                from_m: (x, y - 1.0),
                to_m: (x, y + 1.0),
                depth_m: 0.06,
                radius_m: 0.008,
                reflection: -1.0,
            }],
        }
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
        let empty = Medium {
            cylinders: vec![],
            ..rebar(0.0, 0.0)
        };
        let v = empty.velocity_m_per_ns();
        assert!((v - 0.1176).abs() < 1e-3);
        let direct = ANTENNA.trace(&empty, 0.0, 0.0);
        for dx in [0.0, 0.05, 0.1] {
            let t = reflection_time(&ANTENNA.trace(&rebar(dx, 0.0), 0.0, 0.0), &direct)
                - ANTENNA.time_zero_ns;
            // Each leg to the nearest point of the bar's surface: axis distance less the radius.
            let leg = |x: f64| (x * x + 0.06f64 * 0.06).sqrt() - 0.008;
            let want = (leg(dx - 0.05) + leg(dx + 0.05)) / v;
            assert!((t - want).abs() < 0.02, "{dx} m: {t:.3} vs {want:.3} ns");
        }
    }

    #[test]
    fn a_revisit_with_a_lateral_offset_sees_the_target_weaker_and_later() {
        let empty = Medium {
            cylinders: vec![],
            ..rebar(0.0, 0.0)
        };
        let direct = ANTENNA.trace(&empty, 0.0, 0.0);
        // A pipe along the track seen from 10 cm aside.
        let along = |y: f64| Medium {
            cylinders: vec![Cylinder {
                from_m: (-1.0, y),
                to_m: (1.0, y),
                depth_m: 0.06,
                radius_m: 0.008,
                reflection: -1.0,
            }],
            ..rebar(0.0, 0.0)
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
    fn the_ricker_wavelet_peaks_at_zero_and_has_no_mean() {
        assert_eq!(ricker(0.0, 500.0), 1.0);
        let area: f64 = (-400..400)
            .map(|i| ricker(i as f64 * 0.01, 500.0) * 0.01)
            .sum();
        assert!(area.abs() < 1e-6);
    }
}
