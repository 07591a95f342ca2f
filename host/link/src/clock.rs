//! The board's clock seen from the host.
//!
//! The board stamps everything in ticks of its own oscillator (`Hello::clock_hz`), which
//! starts at its own zero and runs a few tens of ppm off the host's clock. Each `Ping` and
//! its `TimeSync` reply is a two-way time transfer with four stamps: the host's send time
//! `t1` and receive time `t4` (host nanoseconds), the board's receive tick `t2` and send tick
//! `t3`. The midpoints of `[t1, t4]` and `[t2, t3]` are the same instant within half the
//! round trip `(t4 − t1) − (t3 − t2)`, and exactly so when the two ways take equally long.
//!
//! Delays on the link vary (USB polling, a reply waiting for its frame to be packed), and
//! only ever add time, so the exchanges with the shortest round trips are the ones to trust:
//! [`BoardClock`] keeps the last minute of exchanges, takes the shortest round trip in each
//! of [`SEGMENTS`] stretches of it, and fits host time against board time through them (an
//! offset and a rate, so that drift is followed).

use std::collections::VecDeque;

use groundenc_protocol::TimeSync;

/// Exchanges kept: a minute of pings at 10 Hz.
pub const WINDOW: usize = 600;

/// Stretches of the window, each giving its shortest round trip to the fit.
pub const SEGMENTS: usize = 8;

/// One ping and its reply: the four stamps of a two-way time transfer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exchange {
    /// When the host sent the ping, host ns.
    pub host_send_ns: u64,
    /// When the board had the ping, board ticks.
    pub board_receive_tick: u64,
    /// When the board sent the reply, board ticks.
    pub board_send_tick: u64,
    /// When the host had the reply, host ns.
    pub host_receive_ns: u64,
}

impl Exchange {
    /// The exchange a `TimeSync` reply closes, its frame (`frame_len` bytes on the wire at
    /// `baud`, 8N1) complete at `frame_end_ns`: the board stamps when the frame's first byte
    /// leaves, so the frame's own transmission time is taken off.
    pub fn new(reply: &TimeSync, frame_end_ns: u64, frame_len: usize, baud: u32) -> Self {
        let transmission_ns = frame_len as u64 * 10 * 1_000_000_000 / u64::from(baud.max(1));
        Self {
            host_send_ns: reply.host_send_ns,
            board_receive_tick: reply.board_receive_tick,
            board_send_tick: reply.board_send_tick,
            host_receive_ns: frame_end_ns
                .saturating_sub(transmission_ns)
                .max(reply.host_send_ns),
        }
    }
}

/// Why an exchange was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ExchangeError {
    /// A reply received before its ping was sent, or sent before it was received.
    #[error("the stamps go backwards (host {host_send_ns} → {host_receive_ns} ns, board {board_receive_tick} → {board_send_tick} ticks)")]
    Backwards {
        /// `t1`.
        host_send_ns: u64,
        /// `t4`.
        host_receive_ns: u64,
        /// `t2`.
        board_receive_tick: u64,
        /// `t3`.
        board_send_tick: u64,
    },
    /// An exchange older than the last one kept (a reply out of order or repeated).
    #[error("an exchange older than the last one")]
    OutOfOrder,
}

/// The fitted map from board time to host time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockEstimate {
    /// Host ns at the reference board tick.
    pub host_ns_at_reference: f64,
    /// The reference board tick (the first exchange's receive tick).
    pub reference_tick: u64,
    /// Host seconds per board second (1 + drift).
    pub rate: f64,
    /// Half the shortest round trip among the exchanges fitted, s: an exchange's offset is
    /// never further than this from the truth.
    pub round_trip_bound_s: f64,
    /// Exchanges the fit went through.
    pub exchanges_fitted: usize,
}

/// Board ticks to host time, from the `TimeSync` exchanges.
#[derive(Debug, Clone)]
pub struct BoardClock {
    clock_hz: f64,
    exchanges: VecDeque<Exchange>,
    reference: Option<(u64, u64)>,
    estimate: Option<ClockEstimate>,
    refused: u64,
}

impl BoardClock {
    /// A clock running at `clock_hz` (from the board's `Hello`), with nothing observed.
    pub fn new(clock_hz: f64) -> Self {
        Self {
            clock_hz,
            exchanges: VecDeque::with_capacity(WINDOW),
            reference: None,
            estimate: None,
            refused: 0,
        }
    }

    /// Board ticks as board seconds (from the board's zero).
    pub fn board_seconds(&self, tick: u64) -> f64 {
        tick as f64 / self.clock_hz
    }

    /// Takes one exchange and refits. A bad one is refused (and counted), changing nothing.
    pub fn observe(&mut self, exchange: Exchange) -> Result<(), ExchangeError> {
        let e = exchange;
        if e.host_receive_ns < e.host_send_ns || e.board_send_tick < e.board_receive_tick {
            self.refused += 1;
            return Err(ExchangeError::Backwards {
                host_send_ns: e.host_send_ns,
                host_receive_ns: e.host_receive_ns,
                board_receive_tick: e.board_receive_tick,
                board_send_tick: e.board_send_tick,
            });
        }
        if self
            .exchanges
            .back()
            .is_some_and(|last| e.host_send_ns <= last.host_send_ns)
        {
            self.refused += 1;
            return Err(ExchangeError::OutOfOrder);
        }
        let reference = *self
            .reference
            .get_or_insert((e.host_send_ns, e.board_receive_tick));
        if self.exchanges.len() == WINDOW {
            self.exchanges.pop_front();
        }
        self.exchanges.push_back(e);
        self.estimate = Some(self.fit(reference));
        Ok(())
    }

    /// The current estimate; `None` before the first exchange.
    pub fn estimate(&self) -> Option<&ClockEstimate> {
        self.estimate.as_ref()
    }

    /// Exchanges refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// When board tick `tick` was, in host ns; `None` before the first exchange.
    pub fn host_ns(&self, tick: u64) -> Option<f64> {
        let e = self.estimate?;
        let since_s = (tick as f64 - e.reference_tick as f64) / self.clock_hz;
        Some(e.host_ns_at_reference + e.rate * since_s * 1e9)
    }

    /// An exchange as (board s, host ns, round trip s), both times from the reference.
    fn midpoint(&self, e: &Exchange, (host_ref, tick_ref): (u64, u64)) -> (f64, f64, f64) {
        let host = |ns: u64| ns as f64 - host_ref as f64;
        let board = |tick: u64| (tick as f64 - tick_ref as f64) / self.clock_hz;
        let board_s = 0.5 * (board(e.board_receive_tick) + board(e.board_send_tick));
        let host_ns = 0.5 * (host(e.host_send_ns) + host(e.host_receive_ns));
        let round_trip_s = (host(e.host_receive_ns) - host(e.host_send_ns)) * 1e-9
            - (board(e.board_send_tick) - board(e.board_receive_tick));
        (board_s, host_ns, round_trip_s)
    }

    /// The line through the shortest round trip of each stretch of the window.
    fn fit(&self, reference: (u64, u64)) -> ClockEstimate {
        let points: Vec<(f64, f64, f64)> = self
            .exchanges
            .iter()
            .map(|e| self.midpoint(e, reference))
            .collect();
        let per = points.len().div_ceil(SEGMENTS);
        let best: Vec<(f64, f64, f64)> = points
            .chunks(per)
            .filter_map(|c| c.iter().copied().min_by(|a, b| a.2.total_cmp(&b.2)))
            .collect();
        let n = best.len() as f64;
        let (mean_b, mean_h) = (
            best.iter().map(|p| p.0).sum::<f64>() / n,
            best.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let sbb: f64 = best.iter().map(|p| (p.0 - mean_b).powi(2)).sum();
        let sbh: f64 = best.iter().map(|p| (p.0 - mean_b) * (p.1 - mean_h)).sum();
        // A rate needs exchanges a second apart at least; until then the board runs at 1.
        let rate = if sbb > 1.0 { sbh / sbb * 1e-9 } else { 1.0 };
        ClockEstimate {
            host_ns_at_reference: reference.0 as f64 + mean_h - rate * mean_b * 1e9,
            reference_tick: reference.1,
            rate,
            round_trip_bound_s: 0.5 * best.iter().map(|p| p.2).fold(f64::INFINITY, f64::min),
            exchanges_fitted: best.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A board whose clock starts `offset_s` after the host's zero and runs `drift` fast, with
    /// link delays drawn by `delays` (outbound, on-board, return), in s.
    fn exchange(
        host_send_s: f64,
        (offset_s, drift, clock_hz): (f64, f64, f64),
        (out_s, on_board_s, back_s): (f64, f64, f64),
    ) -> Exchange {
        let tick = |host_s: f64| ((host_s - offset_s) * (1.0 + drift) * clock_hz).round() as u64;
        let receive = host_send_s + out_s;
        let send = receive + on_board_s;
        Exchange {
            host_send_ns: (host_send_s * 1e9) as u64,
            board_receive_tick: tick(receive),
            board_send_tick: tick(send),
            host_receive_ns: ((send + back_s) * 1e9) as u64,
        }
    }

    #[test]
    fn the_offset_and_drift_are_found_through_the_shortest_round_trips() {
        let truth = (3.25, 40e-6, 84e6);
        let mut clock = BoardClock::new(truth.2);
        // A minute of pings at 10 Hz; the reply waits 0–10 ms for its frame, the USB link
        // adds 1 ms each way and up to 0.5 ms more.
        let mut state = 1u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for k in 0..600 {
            let delays = (
                1e-3 + 0.5e-3 * uniform(),
                20e-6,
                1e-3 + 0.5e-3 * uniform() + 10e-3 * uniform(),
            );
            clock
                .observe(exchange(100.0 + 0.1 * k as f64, truth, delays))
                .unwrap();
        }
        let at_host_s = 160.0;
        let tick = ((at_host_s - truth.0) * (1.0 + truth.1) * truth.2) as u64;
        let error_s = clock.host_ns(tick).unwrap() * 1e-9 - at_host_s;
        assert!(error_s.abs() < 100e-6, "{error_s:e} s");
        let e = clock.estimate().unwrap();
        assert!(((e.rate - 1.0) + truth.1).abs() < 5e-6, "rate {}", e.rate);
        assert_eq!(e.exchanges_fitted, SEGMENTS);
        assert!(error_s.abs() <= e.round_trip_bound_s, "{e:?}");
    }

    #[test]
    fn a_backwards_or_repeated_exchange_is_refused_and_changes_nothing() {
        let truth = (0.0, 0.0, 1e6);
        let mut clock = BoardClock::new(truth.2);
        let good = exchange(1.0, truth, (1e-3, 1e-5, 1e-3));
        clock.observe(good).unwrap();
        let before = *clock.estimate().unwrap();
        let backwards = Exchange {
            host_receive_ns: 0,
            ..exchange(2.0, truth, (1e-3, 1e-5, 1e-3))
        };
        assert!(matches!(
            clock.observe(backwards),
            Err(ExchangeError::Backwards { .. })
        ));
        assert_eq!(clock.observe(good), Err(ExchangeError::OutOfOrder));
        assert_eq!(clock.refused(), 2);
        assert_eq!(*clock.estimate().unwrap(), before);
        // One exchange: the offset within half its round trip, the rate taken as 1.
        let error_s = clock.host_ns(1_000_000).unwrap() * 1e-9 - 1.0;
        assert!(error_s.abs() <= before.round_trip_bound_s + 1e-9);
        assert_eq!(before.rate, 1.0);
    }
}
