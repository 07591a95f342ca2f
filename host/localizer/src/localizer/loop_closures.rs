//! The localizer's loop closures: which earlier submaps a new one is proposed against,
//! registering them with the method, and the consistency check before a GPR factor enters
//! the graph ([`crate::closures`] holds the gate's and the check's rules).

use super::*;

impl Localizer<'_> {
    /// Submap `i`'s direction of travel on the ground by the estimate (unit, x-y).
    fn travel_direction(&self, i: usize) -> Option<Vector2<f64>> {
        let s = &self.submaps[i];
        let heading = self.pose(s.start_key)?.rot * Vector3::new(s.wheel_direction, 0.0, 0.0);
        let direction = Vector2::new(heading.x, heading.y);
        (direction.norm() > 1e-6).then(|| direction.normalize())
    }

    /// The keyframe of B's first column in A's direction (its end when reversed, where
    /// there is one), and what to add to the along-track offset to it to get the shift.
    fn first_in_direction_of_a(&self, b: usize, reversed: bool) -> (usize, f64) {
        let sb = &self.submaps[b];
        match (reversed, sb.end_key) {
            (false, _) => (sb.start_key, 0.0),
            (true, Some(end)) => (end, 0.0),
            (true, None) => (sb.start_key, -sb.length_m),
        }
    }

    /// What the estimate predicts of the pair (A, B), with the joint marginal covariance
    /// of the two poses carried through the GPR factor's Jacobians.
    fn predict_pair(&self, a: usize, b: usize) -> Option<Predicted> {
        let (ua, ub) = (self.travel_direction(a)?, self.travel_direction(b)?);
        let heading_cos = ua.dot(&ub);
        let (from, to) = (
            self.submaps[a].start_key,
            self.first_in_direction_of_a(b, heading_cos < 0.0),
        );
        let keys = [pose_key(from), pose_key(to.0)];
        let mut values = Values::new();
        for (k, key) in [from, to.0].into_iter().zip(keys) {
            values.insert(key, self.pose(k)?);
        }
        let offset = GroundOffsetFactor::new(
            keys[0],
            keys[1],
            [0.0, 0.0],
            self.lever_arm(),
            NoiseModel::unit(2),
        );
        let (s, jacobians) = offset.evaluate(&values).ok()?;
        let joint = self.isam.joint_marginal_covariance(&keys).ok()?;
        let mut j = nalgebra::DMatrix::zeros(2, 12);
        j.view_mut((0, 0), (2, 6)).copy_from(&jacobians[0]);
        j.view_mut((0, 6), (2, 6)).copy_from(&jacobians[1]);
        let c = &j * &joint * j.transpose();
        let direction = self.submaps[a].wheel_direction;
        Some(Predicted {
            shift_m: direction * s[0] + to.1,
            across_m: s[1],
            covariance: Matrix2::new(c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]),
            heading_cos,
            yaw_variance: joint[(2, 2)] + joint[(8, 8)] - 2.0 * joint[(2, 8)],
        })
    }

    /// The true ground line of submap `i` (antenna at its first and last trace).
    fn true_line(&self, i: usize) -> Option<[[f64; 2]; 2]> {
        let truth = self.truth.as_ref()?;
        let s = &self.submaps[i];
        let (p0, p1) = (truth.at(s.time_s[0])?, truth.at(s.time_s[1])?);
        Some([[p0.x, p0.y], [p1.x, p1.y]])
    }

    /// How submaps A and B truly lie to each other, where the sequence has a truth.
    fn true_relation(&self, a: usize, b: usize) -> Option<Relation> {
        Some(Relation::between(self.true_line(a)?, self.true_line(b)?))
    }

    /// How far the truth of a proposed pair lies from the estimate's prediction, in its
    /// sigmas, where the pair truly shares ground (simulated truth).
    fn prediction_error_z(&self, b: usize, candidate: &Candidate) -> Option<f64> {
        let gate = candidate.gate?;
        let relation = self.true_relation(candidate.a, b)?;
        // The truth's shift refers to B's end where it runs the other way: compare like
        // with like.
        let shares = relation.classify(&PairRules::default()) == Some(true)
            && relation.reversed == candidate.reversed;
        let z = (relation.shift_m - gate.predicted_shift_m) / gate.predicted_sigma_m;
        (shares && z.is_finite()).then_some(z)
    }

    /// The pairs the detection proposes for the new submap `b`: earlier submap, reversed,
    /// the estimate's gate.
    fn candidates(&self, b: usize) -> Vec<Result<Candidate, GateMiss>> {
        let config = &self.config.closures;
        let sb = &self.submaps[b];
        let earlier =
            (0..b).filter(|&a| self.submaps[a].time_s[1] + config.min_gap_s <= sb.time_s[0]);
        match self.config.detection {
            Detection::Oracle => {
                let Some(line_b) = self.true_line(b) else {
                    return Vec::new();
                };
                earlier
                    .filter_map(|a| {
                        let relation = Relation::between(self.true_line(a)?, line_b);
                        (relation.classify(&PairRules::default()) == Some(true)).then_some(Ok(
                            Candidate {
                                a,
                                reversed: relation.reversed,
                                gate: None,
                            },
                        ))
                    })
                    .collect()
            }
            Detection::Own => earlier
                .map(|a| {
                    self.propose(a, b)
                        .inspect_err(|miss| tracing::debug!("not proposed {a} → {b}: {miss:?}"))
                })
                .collect(),
        }
    }

    /// Whether the estimate proposes the pair (A, B), and with what search window.
    fn propose(&self, a: usize, b: usize) -> Result<Candidate, GateMiss> {
        let config = &self.config.closures;
        // Cheap before the joint marginal: roughly parallel or antiparallel.
        let (ua, ub) = (self.travel_direction(a), self.travel_direction(b));
        let (Some(ua), Some(ub)) = (ua, ub) else {
            return Err(GateMiss::Heading);
        };
        if ua.dot(&ub).abs() < config.heading_prefilter_rad.cos() {
            return Err(GateMiss::Heading);
        }
        let predicted = self.predict_pair(a, b).ok_or(GateMiss::Heading)?;
        let searchable =
            Engineered::default().shifts(&self.submaps[a].images[0], &self.submaps[b].images[0]);
        let g = gate(
            &predicted,
            self.config.submap.resolution_m,
            searchable,
            config,
        )?;
        let across_sigma_m = predicted.covariance[(1, 1)].max(0.0).sqrt();
        tracing::debug!(
            "proposed {a} → {b}: shift {:+.3} ± {:.3} m, across {:+.3} ± {across_sigma_m:.3} m",
            predicted.shift_m,
            predicted.covariance[(0, 0)].sqrt(),
            predicted.across_m,
        );
        Ok(Candidate {
            a,
            reversed: predicted.heading_cos < 0.0,
            gate: Some(g),
        })
    }

    /// Registers one candidate with the method; `None` when the model refuses it.
    fn register(&mut self, b: usize, candidate: &Candidate) -> Option<Match> {
        let &Candidate { a, reversed, gate } = candidate;
        let across_checked = candidate.across_checked();
        let window = gate.map(|g| g.window);
        let config = self.config.closures;
        let (sa, sb) = (&self.submaps[a], &self.submaps[b]);
        let resolution = self.config.submap.resolution_m;
        let started = Instant::now();
        let found = match self.method {
            Method::Odometry => None,
            Method::Engineered => Engineered::default()
                .register_within(
                    &sa.images[0],
                    &sb.images[usize::from(reversed)],
                    resolution,
                    window,
                )
                .filter(|r| r.score >= config.engineered_min_score)
                .map(|r| Match {
                    a,
                    reversed,
                    shift_m: r.shift_m,
                    sigma_m: config.engineered_sigma_m,
                    model_sigma_m: config.engineered_sigma_m,
                    score: r.score,
                    // A correlation peak says alike, not the same ground: a
                    // neighbouring pass over a regular mat correlates too.
                    shares_ground: false,
                    across_checked,
                }),
            #[cfg(not(feature = "learned"))]
            Method::Learned(never) => match *never {},
            #[cfg(feature = "learned")]
            Method::Learned(model) => {
                let (fa, fb) = (sa.features.as_ref()?, sb.features.as_ref()?);
                let features = model.correlate_within(&fa[0], &fb[usize::from(reversed)], window);
                let p = model.predict(&features, [sa.saliency, sb.saliency]);
                tracing::debug!(
                    "submaps {a} and {b}: overlap {:.2}, salient {}, shift {:+.3} m{}{}",
                    p.overlap,
                    p.salient,
                    p.linear_m,
                    window
                        .map(|(lo, hi)| format!(
                            " in [{:+.2}, {:+.2}] m",
                            lo as f64 * resolution,
                            hi as f64 * resolution
                        ))
                        .unwrap_or_default(),
                    self.true_relation(a, b)
                        .map(|t| format!(", truth {:+.3} m", t.shift_m))
                        .unwrap_or_default()
                );
                // Never stricter than the model's own point (another checkpoint's may be
                // lower), and nothing where the model's gates accept nothing.
                let own = model.calibration.min_overlap;
                let windowed = if own >= NONE_ACCEPTED {
                    own
                } else {
                    config.learned_min_overlap_windowed.min(own)
                };
                let accepted = match window {
                    Some(_) => p.accepted_at(windowed),
                    None => p.accepted,
                };
                accepted.then(|| Match {
                    a,
                    reversed,
                    shift_m: p.linear_m,
                    sigma_m: p.sigma_m.max(config.learned_sigma_floor_m),
                    model_sigma_m: p.sigma_m,
                    score: p.overlap,
                    shares_ground: true,
                    across_checked,
                })
            }
            Method::Oracle => {
                let relation = self.true_relation(a, b)?;
                (relation.classify(&PairRules::default()) == Some(true)).then_some(Match {
                    a,
                    reversed,
                    shift_m: relation.shift_m,
                    sigma_m: config.oracle_sigma_m,
                    model_sigma_m: config.oracle_sigma_m,
                    score: relation.shared,
                    shares_ground: true,
                    across_checked,
                })
            }
        };
        self.model_s += started.elapsed().as_secs_f64();
        found
    }

    /// Whether a match lies farther from the estimate's prediction than the shift gate
    /// allows (said and counted). The oracle's true shift is never refused: it is the
    /// reference the models are judged against.
    fn off_prediction(&mut self, b: usize, candidate: &Candidate, m: &Match) -> bool {
        let Some(g) = candidate.gate else {
            return false;
        };
        if matches!(self.method, Method::Oracle)
            || g.admits(m.shift_m, m.model_sigma_m, &self.config.closures)
        {
            return false;
        }
        self.counts.off_prediction += 1;
        tracing::debug!(
            "closure {} → {b}: shift {:+.3} m, predicted {:+.3} ± {:.3} m: off the prediction",
            candidate.a,
            m.shift_m,
            g.predicted_shift_m,
            g.joint_sigma_m(m.model_sigma_m)
        );
        true
    }

    /// Proposes, registers and checks closures for the new submap `b`.
    pub(super) fn close_loops(&mut self, b: usize) {
        self.expire_pending(b);
        let mut candidates = Vec::new();
        for result in self.candidates(b) {
            match result {
                Ok(candidate) => {
                    if let Some(z) = self.prediction_error_z(b, &candidate) {
                        self.prediction_z.push(z);
                    }
                    candidates.push(candidate)
                }
                Err(miss) => {
                    *self
                        .counts
                        .not_proposed
                        .entry(format!("{miss:?}").to_lowercase())
                        .or_default() += 1
                }
            }
        }
        self.counts.proposed += candidates.len() as u64;
        let mut matches: Vec<Match> = Vec::new();
        for candidate in candidates {
            match self.register(b, &candidate) {
                Some(m) => {
                    if !self.off_prediction(b, &candidate, &m) {
                        matches.push(m);
                    }
                }
                None => {
                    self.counts.refused_by_model += 1;
                    tracing::debug!(
                        "closure {} → {b}: refused by the {} model",
                        candidate.a,
                        self.method.name()
                    );
                }
            }
        }
        // Of a submap's matches, the best (the paper's rule for the engineered model).
        matches.sort_by(|x, y| y.score.total_cmp(&x.score));
        self.counts.superseded += matches.len().saturating_sub(1) as u64;
        let Some(best) = matches.into_iter().next() else {
            return;
        };
        let closure = self.closure(&best, b);
        self.closures.push(closure);
        let id = self.closures.len() - 1;
        let innovations = |status: ClosureStatus, this: &Self| -> Vec<Innovation> {
            this.closures
                .iter()
                .enumerate()
                .filter(|&(i, c)| c.status == status && i != id)
                .filter_map(|(i, c)| this.innovation(i, c))
                .collect()
        };
        let (accepted, pending) = (
            innovations(ClosureStatus::Accepted, self),
            innovations(ClosureStatus::Pending, self),
        );
        let Some(new) = self.innovation(id, &self.closures[id]) else {
            return;
        };
        match judge(&new, &accepted, &pending, &self.config.closures) {
            Verdict::Accept(ids) => {
                for i in ids {
                    self.accept(i);
                }
            }
            Verdict::Inconsistent => {
                self.counts.inconsistent += 1;
                self.closures[id].status = ClosureStatus::Inconsistent;
                tracing::debug!(
                    "closure {} → {b}: inconsistent with accepted closures (innovation {:+.3} m)",
                    best.a,
                    new.innovation_m
                );
            }
            Verdict::Pending => {
                tracing::debug!("closure {} → {b}: waits for support", best.a);
            }
        }
    }

    /// The factor a match makes: its keyframes and measurement.
    fn closure(&self, m: &Match, b: usize) -> Closure {
        let sa = &self.submaps[m.a];
        let from = sa.start_key;
        let (to, correction) = self.first_in_direction_of_a(b, m.reversed);
        let along_a = m.shift_m - correction;
        let measured_m = sa.wheel_direction * along_a;
        let truth = self.truth.as_ref().and_then(|truth| {
            let (p0, p1) = (truth.at(sa.time_s[0])?, truth.at(sa.time_s[1])?);
            let direction = (p1 - p0).normalize();
            let (q0, q1) = (
                truth.at(self.keyframes[from].time_s)?,
                truth.at(self.keyframes[to].time_s)?,
            );
            let relation = self.true_relation(m.a, b)?;
            let truly_shared = relation.lateral_m < 0.25
                && relation.cos > 20f64.to_radians().cos()
                && relation.shared > 0.0;
            Some((
                sa.wheel_direction * direction.dot(&(q1 - q0)),
                !truly_shared,
            ))
        });
        Closure {
            a: m.a,
            b,
            reversed: m.reversed,
            shift_m: m.shift_m,
            sigma_m: m.sigma_m,
            model_sigma_m: m.model_sigma_m,
            keyframes: [from, to],
            measured_m,
            // Asserting one line for a match between neighbouring passes would bend the
            // trajectory: only where the estimate or the verification rules that out.
            on_one_line: m.across_checked || m.shares_ground,
            across_checked: m.across_checked,
            true_m: truth.map(|t| t.0),
            false_match: truth.map(|t| t.1),
            status: ClosureStatus::Pending,
            odometer_m: [
                self.keyframes[from].odometer_m,
                self.keyframes[to].odometer_m,
            ],
        }
    }

    /// What the current estimate predicts a closure's factor measures, m.
    fn predicted(&self, c: &Closure) -> Option<f64> {
        let (a, b) = (self.pose(c.keyframes[0])?, self.pose(c.keyframes[1])?);
        let l = self.lever_arm();
        let (qa, qb) = (a.t + a.rot * l, b.t + b.rot * l);
        Some((a.rot.inverse() * (qb - qa)).x)
    }

    fn innovation(&self, id: usize, c: &Closure) -> Option<Innovation> {
        let config = &self.config.closures;
        Some(Innovation {
            id,
            innovation_m: c.measured_m - self.predicted(c)?,
            // Agreement is judged by what the model itself knows of its error: the factor's
            // floor would let an alias one rebar spacing off agree with the truth.
            sigma_m: c.model_sigma_m,
            odometer_m: c.odometer_m,
            support_needed: if c.across_checked {
                config.min_support
            } else {
                config.min_support_unchecked
            },
        })
    }

    /// Pending closures that no later submap can support any more.
    fn expire_pending(&mut self, b: usize) {
        let odometer = self.keyframes[self.submaps[b].start_key].odometer_m;
        let reach = self.config.closures.neighbourhood_m;
        for c in &mut self.closures {
            if c.status == ClosureStatus::Pending && c.odometer_m[1] + reach < odometer {
                c.status = ClosureStatus::Unsupported;
                self.counts.unsupported += 1;
                tracing::debug!("closure {} → {}: expired without support", c.a, c.b);
            }
        }
    }

    /// Puts closure `i` into the graph with the next keyframe's update (counted once the
    /// smoother has taken it).
    fn accept(&mut self, i: usize) {
        let c = &mut self.closures[i];
        c.status = ClosureStatus::Accepted;
        let closures = &self.config.closures;
        let (from, to) = (pose_key(c.keyframes[0]), pose_key(c.keyframes[1]));
        let lever_arm = Vector3::from(self.config.lever_arm_m);
        let robust = |n: NoiseModel| {
            n.robust(RobustKernel::Cauchy {
                k: closures.cauchy_k,
            })
        };
        let added = if c.on_one_line {
            // The models accept pairs that share ground: B's first column lies on A's
            // line, within the antennas' footprint and the cart's sway.
            let noise = NoiseModel::diagonal(&[c.sigma_m, closures.lateral_sigma_m])
                .and_then(robust)
                .expect("positive sigmas and kernel");
            self.pending_factors.add(GroundOffsetFactor::new(
                from,
                to,
                [c.measured_m, 0.0],
                lever_arm,
                noise,
            ))
        } else {
            let noise = NoiseModel::isotropic(1, c.sigma_m)
                .and_then(robust)
                .expect("a positive sigma and kernel");
            self.pending_factors
                .add(AlongTrackFactor::new(from, to, c.measured_m, noise).with_lever_arm(lever_arm))
        };
        if let Err(e) = added {
            tracing::warn!("loop closure: submap {} → {} refused: {e}", c.a, c.b);
            c.status = ClosureStatus::Refused;
            self.counts.refused_by_smoother += 1;
            return;
        }
        self.pending_closures.push(i);
        tracing::debug!(
            "loop closure: submap {} → {} ({}), {:+.3} m ± {:.3} m between keyframes {} and {}{}",
            c.a,
            c.b,
            if c.reversed { "reversed" } else { "same way" },
            c.measured_m,
            c.sigma_m,
            c.keyframes[0],
            c.keyframes[1],
            c.true_m
                .map(|t| format!(", truth {t:+.3} m"))
                .unwrap_or_default()
        );
    }

    /// The closures that went into the graph with the last update: counted, and told.
    pub(super) fn closures_entered(&mut self, events: &mut Vec<Event>) {
        for i in std::mem::take(&mut self.pending_closures) {
            let c = &self.closures[i];
            self.counts.accepted += 1;
            if c.false_match == Some(true) {
                self.counts.accepted_false_matches += 1;
            }
            if c.true_m.is_some_and(|t| (t - c.measured_m).abs() <= 0.05) {
                self.counts.accepted_within_5cm += 1;
            }
            events.push(Event::Closure(c.clone()));
        }
    }

    /// The closures the smoother refused with the last update.
    pub(super) fn closures_refused(&mut self) {
        for i in std::mem::take(&mut self.pending_closures) {
            self.closures[i].status = ClosureStatus::Refused;
            self.counts.refused_by_smoother += 1;
        }
    }
}
