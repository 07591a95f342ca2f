//! The wheel encoder: counts from a timer in encoder mode, or from pin-change interrupts
//! through a software ×4 quadrature decoder; counts to metres.

use embedded_hal::digital::{ErrorKind, InputPin};

/// Where the wheel is, as the encoder knows it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EncoderReading {
    /// ×4 quadrature count since start, signed.
    pub count: i64,
    /// Tick of the last edge.
    pub last_edge_tick: u64,
    /// Illegal transitions since start (software decoding only).
    pub illegal_transitions: u32,
}

/// Counts ↔ metres for a wheel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    /// Lines per revolution of one channel (1024 on the rig).
    pub ppr: u16,
    /// Wheel circumference, metres.
    pub circumference_m: f32,
}

impl WheelGeometry {
    /// ×4 counts per revolution.
    pub fn counts_per_rev(&self) -> u32 {
        4 * u32::from(self.ppr)
    }

    /// Distance for `counts` ×4 counts, metres.
    pub fn counts_to_m(&self, counts: i64) -> f32 {
        counts as f32 * self.circumference_m / self.counts_per_rev() as f32
    }

    /// Whole counts in `distance_m`, rounded, at least 1.
    pub fn m_to_counts(&self, distance_m: f32) -> u32 {
        // `core` has no float rounding; micromath's is the same on the host and the board.
        let counts = distance_m / self.circumference_m * self.counts_per_rev() as f32;
        (micromath::F32Ext::round(counts) as u32).max(1)
    }
}

/// What one pin change did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// One count forward.
    Forward,
    /// One count backward.
    Backward,
    /// Neither pin changed (a bounce already undone).
    None,
    /// Both pins changed at once: a count was missed; the direction is unknown.
    Illegal,
}

/// Software ×4 quadrature decoder, fed from pin-change interrupts on both channels.
///
/// Forward is the Gray sequence 00 → 01 → 11 → 10 → 00 of (A, B).
#[derive(Debug, Clone)]
pub struct QuadratureDecoder {
    state: u8,
    reading: EncoderReading,
}

/// Step for `(previous << 2) | next` states of (A, B).
const STEPS: [Step; 16] = {
    use Step::*;
    [
        None, Forward, Backward, Illegal, // from 00
        Backward, None, Illegal, Forward, // from 01
        Forward, Illegal, None, Backward, // from 10
        Illegal, Backward, Forward, None, // from 11
    ]
};

const fn ab(a: bool, b: bool) -> u8 {
    ((a as u8) << 1) | b as u8
}

impl QuadratureDecoder {
    /// A decoder whose pins read `a` and `b` now.
    pub fn new(a: bool, b: bool) -> Self {
        Self {
            state: ab(a, b),
            reading: EncoderReading::default(),
        }
    }

    /// Takes the pins' new levels at `tick`.
    pub fn on_edge(&mut self, a: bool, b: bool, tick: u64) -> Step {
        let next = ab(a, b);
        let step = STEPS[usize::from(self.state << 2 | next)];
        self.state = next;
        match step {
            Step::Forward => self.reading.count += 1,
            Step::Backward => self.reading.count -= 1,
            Step::Illegal => self.reading.illegal_transitions += 1,
            Step::None => return step,
        }
        self.reading.last_edge_tick = tick;
        step
    }

    /// Reads both pins (from the pin-change interrupt) and takes their levels.
    pub fn on_pin_change<A: InputPin, B: InputPin>(
        &mut self,
        a: &mut A,
        b: &mut B,
        tick: u64,
    ) -> Result<Step, ErrorKind> {
        use embedded_hal::digital::Error;
        let a = a.is_high().map_err(|e| e.kind())?;
        let b = b.is_high().map_err(|e| e.kind())?;
        Ok(self.on_edge(a, b, tick))
    }

    /// The count so far.
    pub fn reading(&self) -> EncoderReading {
        self.reading
    }
}

/// A timer in encoder mode, with input capture of the last edge.
pub trait EncoderTimer {
    /// Width of the timer's counter, 16 or 32.
    const BITS: u32;
    /// The counter, wrapping at `2^BITS`.
    fn count(&mut self) -> u32;
    /// Tick of the last captured edge, if one was captured since the last call.
    fn captured_edge_tick(&mut self) -> Option<u64>;
}

/// Counts from a hardware encoder timer, extended to 64 bits.
///
/// Call [`HardwareEncoder::update`] more often than the wheel can turn half the counter's
/// range (for a 16-bit timer and 4096 counts a revolution: 8 revolutions).
pub struct HardwareEncoder<T> {
    timer: T,
    last_raw: u32,
    reading: EncoderReading,
}

impl<T: EncoderTimer> HardwareEncoder<T> {
    /// Starts counting from the timer's present value.
    pub fn new(mut timer: T) -> Self {
        let last_raw = timer.count();
        Self {
            timer,
            last_raw,
            reading: EncoderReading::default(),
        }
    }

    /// The timer, for the board's wiring.
    pub fn timer_mut(&mut self) -> &mut T {
        &mut self.timer
    }

    /// Reads the timer and returns the extended count.
    pub fn update(&mut self) -> EncoderReading {
        let raw = self.timer.count();
        let shift = 64 - T::BITS;
        // The difference modulo 2^BITS, sign-extended: short moves either way, across wraps.
        let delta = ((u64::from(raw.wrapping_sub(self.last_raw)) << shift) as i64) >> shift;
        self.last_raw = raw;
        self.reading.count += delta;
        if let Some(tick) = self.timer.captured_edge_tick() {
            self.reading.last_edge_tick = tick;
        }
        self.reading
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::digital::{Mock as PinMock, State, Transaction};

    /// (A, B) for `n` forward counts from 00.
    fn forward(n: usize) -> impl Iterator<Item = (bool, bool)> {
        [(false, true), (true, true), (true, false), (false, false)]
            .into_iter()
            .cycle()
            .take(n)
    }

    #[test]
    fn four_counts_per_line_forward_and_back() {
        let mut d = QuadratureDecoder::new(false, false);
        for (t, (a, b)) in forward(4096).enumerate() {
            assert_eq!(d.on_edge(a, b, t as u64), Step::Forward);
        }
        assert_eq!(d.reading().count, 4096);
        // Reverse through the same states.
        for (t, (a, b)) in [(true, false), (true, true), (false, true), (false, false)]
            .into_iter()
            .enumerate()
        {
            assert_eq!(d.on_edge(a, b, 5000 + t as u64), Step::Backward);
        }
        assert_eq!(d.reading().count, 4092);
        assert_eq!(d.reading().last_edge_tick, 5003);
    }

    #[test]
    fn both_pins_changing_at_once_is_illegal_and_counted() {
        let mut d = QuadratureDecoder::new(false, false);
        assert_eq!(d.on_edge(true, true, 1), Step::Illegal);
        assert_eq!(d.on_edge(false, false, 2), Step::Illegal);
        assert_eq!(d.on_edge(false, false, 3), Step::None);
        let r = d.reading();
        assert_eq!(
            (r.count, r.illegal_transitions, r.last_edge_tick),
            (0, 2, 2)
        );
    }

    #[test]
    fn pins_are_read_through_embedded_hal() {
        let mut a = PinMock::new(&[Transaction::get(State::Low), Transaction::get(State::High)]);
        let mut b = PinMock::new(&[Transaction::get(State::High), Transaction::get(State::High)]);
        let mut d = QuadratureDecoder::new(false, false);
        assert_eq!(d.on_pin_change(&mut a, &mut b, 10), Ok(Step::Forward));
        assert_eq!(d.on_pin_change(&mut a, &mut b, 20), Ok(Step::Forward));
        a.done();
        b.done();
    }

    struct Timer16 {
        raw: u32,
        edge: Option<u64>,
    }
    impl EncoderTimer for Timer16 {
        const BITS: u32 = 16;
        fn count(&mut self) -> u32 {
            self.raw
        }
        fn captured_edge_tick(&mut self) -> Option<u64> {
            self.edge.take()
        }
    }

    #[test]
    fn a_16_bit_timer_extends_across_wraps_both_ways() {
        let mut e = HardwareEncoder::new(Timer16 {
            raw: 0xFFF0,
            edge: None,
        });
        e.timer.raw = 0x0010; // forward 32 across the wrap
        e.timer.edge = Some(77);
        assert_eq!(e.update().count, 32);
        assert_eq!(e.update().last_edge_tick, 77);
        e.timer.raw = 0xFFE0; // back 48 across the wrap
        assert_eq!(e.update().count, -16);
        for _ in 0..10 {
            e.timer.raw = (e.timer.raw + 30_000) & 0xFFFF;
            e.update();
        }
        assert_eq!(e.update().count, -16 + 300_000);
    }

    #[test]
    fn counts_and_metres_convert_with_the_rig_wheel() {
        let wheel = WheelGeometry {
            ppr: 1024,
            circumference_m: 0.5,
        };
        assert_eq!(wheel.counts_per_rev(), 4096);
        assert!((wheel.counts_to_m(8192) - 1.0).abs() < 1e-6);
        assert!((wheel.counts_to_m(-4096) + 0.5).abs() < 1e-6);
        assert_eq!(wheel.m_to_counts(0.02), 164);
        assert_eq!(wheel.m_to_counts(0.0), 1);
    }
}
