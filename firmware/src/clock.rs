//! The board's one clock: 64-bit monotonic ticks from a wrapping hardware counter.
//!
//! A hardware timer counts `BITS` bits and wraps. An interrupt at every wrap *and* at every
//! half-way point increments a period counter; a reader combines the period with the counter,
//! using the period's parity to tell whether the wrap it sees was already counted. This reads
//! correctly from any context, interrupts included, without a lock, as long as the
//! period interrupt is served within half a wrap (embassy's time drivers use the same scheme).

use core::sync::atomic::{compiler_fence, AtomicU32, Ordering};

/// A free-running hardware counter that counts up and wraps at `2^BITS`.
pub trait HardwareCounter {
    /// Width of the counter, 16 or 32.
    const BITS: u32;
    /// The counter's value now.
    fn count(&self) -> u32;
}

/// Extends a [`HardwareCounter`] to 64 bits.
///
/// The board calls [`ExtendedClock::on_half_period`] from the timer's interrupt twice per wrap:
/// when the counter reaches `2^(BITS-1)` and when it wraps to 0.
pub struct ExtendedClock<C> {
    counter: C,
    // Half-periods elapsed: odd while the counter is in its upper half.
    period: AtomicU32,
    hz: u32,
}

impl<C: HardwareCounter> ExtendedClock<C> {
    /// A clock over `counter`, which ticks `hz` times a second and reads near 0.
    pub const fn new(counter: C, hz: u32) -> Self {
        Self {
            counter,
            period: AtomicU32::new(0),
            hz,
        }
    }

    /// Called from the timer interrupt at each half-way point and each wrap.
    pub fn on_half_period(&self) {
        // Single writer (the interrupt): load + store needs no read-modify-write atomics.
        let p = self.period.load(Ordering::Relaxed);
        self.period.store(p.wrapping_add(1), Ordering::Release);
    }

    /// For boards without a half-period interrupt: call at least once per half wrap (85 s for
    /// a 32-bit counter at 25 MHz), from one context only (the main loop; [`now`](Self::now)
    /// may be read from any, interrupts included, since a period not yet caught up is one
    /// the reading corrects). The period's parity must match the counter's top bit; a
    /// mismatch is one half-period passed.
    pub fn catch_up(&self) {
        let top_bit = (self.counter.count() >> (C::BITS - 1)) & 1;
        if top_bit != self.period.load(Ordering::Relaxed) & 1 {
            self.on_half_period();
        }
    }

    /// Ticks since the counter started, 64 bits: wraps after millennia.
    pub fn now(&self) -> u64 {
        let period = self.period.load(Ordering::Acquire);
        compiler_fence(Ordering::SeqCst);
        let count = self.counter.count();
        extend(period, count, C::BITS)
    }

    /// Ticks per second.
    pub fn hz(&self) -> u32 {
        self.hz
    }

    /// The counter, for the board's interrupt code.
    pub fn counter(&self) -> &C {
        &self.counter
    }
}

/// Combines a half-period count with a counter reading.
///
/// Each half-period is worth `2^(BITS-1)` ticks. When the period is odd the counter should be
/// in its upper half: XOR with the half bit subtracts that half, or, if the counter has
/// already wrapped and the interrupt is still pending, adds it — exactly the missing count.
fn extend(period: u32, count: u32, bits: u32) -> u64 {
    let half_bit = u64::from(period & 1) << (bits - 1);
    let count = u64::from(count) & ((1u64 << bits) - 1);
    (u64::from(period) << (bits - 1)) + (count ^ half_bit)
}

/// Ticks of a `hz` clock to nanoseconds.
pub fn ticks_to_ns(ticks: u64, hz: u32) -> u64 {
    (u128::from(ticks) * 1_000_000_000 / u128::from(hz)) as u64
}

/// Nanoseconds to ticks of a `hz` clock, rounded down.
pub fn ns_to_ticks(ns: u64, hz: u32) -> u64 {
    (u128::from(ns) * u128::from(hz) / 1_000_000_000) as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::cell::Cell;

    struct Counter16(Cell<u32>);
    impl HardwareCounter for Counter16 {
        const BITS: u32 = 16;
        fn count(&self) -> u32 {
            self.0.get()
        }
    }

    /// Advances a simulated 16-bit timer to `t`, serving the half-period interrupt `late`
    /// ticks after it falls due (0 = at once).
    fn run_to(clock: &ExtendedClock<Counter16>, served: &mut u64, t: u64, late: u64) {
        clock.counter().0.set((t & 0xFFFF) as u32);
        while (*served + 1) * 0x8000 + late <= t {
            clock.on_half_period();
            *served += 1;
        }
    }

    #[test]
    fn ticks_are_exact_across_many_wraps_even_with_a_late_interrupt() {
        for late in [0u64, 1, 1000, 0x7FFF] {
            let clock = ExtendedClock::new(Counter16(Cell::new(0)), 1_000_000);
            let mut served = 0;
            let mut previous = 0;
            let mut t = 0u64;
            while t < 20 * 0x1_0000 {
                run_to(&clock, &mut served, t, late);
                let now = clock.now();
                assert_eq!(now, t, "late {late}");
                assert!(now >= previous);
                previous = now;
                t += 977; // not a divisor of the period: readings land everywhere
            }
        }
    }

    #[test]
    fn a_reading_right_at_the_wrap_before_its_interrupt_is_not_a_step_back() {
        let clock = ExtendedClock::new(Counter16(Cell::new(0)), 1);
        let mut served = 0;
        run_to(&clock, &mut served, 0xFFFF, 0);
        assert_eq!(clock.now(), 0xFFFF);
        // The counter wrapped; the interrupt has not run.
        clock.counter().0.set(0x0002);
        assert_eq!(clock.now(), 0x1_0002);
        clock.on_half_period();
        assert_eq!(clock.now(), 0x1_0002);
    }

    #[test]
    fn polled_catching_up_replaces_the_interrupt() {
        let clock = ExtendedClock::new(Counter16(Cell::new(0)), 1);
        let mut t = 0u64;
        while t < 10 * 0x1_0000 {
            clock.counter().0.set((t & 0xFFFF) as u32);
            clock.catch_up();
            assert_eq!(clock.now(), t);
            t += 0x3FFF; // under half a wrap between polls
        }
    }

    #[test]
    fn thirty_two_bit_counters_extend_too() {
        assert_eq!(extend(0, 5, 32), 5);
        assert_eq!(extend(1, 0x8000_0001, 32), 0x8000_0001);
        assert_eq!(extend(1, 3, 32), 0x1_0000_0003);
        assert_eq!(extend(2, 3, 32), 0x1_0000_0003);
        assert_eq!(extend(5, 0x8000_0000, 32), 0x2_8000_0000);
    }

    #[test]
    fn ticks_and_nanoseconds_convert_both_ways() {
        assert_eq!(ticks_to_ns(25_000_000, 25_000_000), 1_000_000_000);
        assert_eq!(ticks_to_ns(1, 25_000_000), 40);
        assert_eq!(ns_to_ticks(1_000_000_000, 25_000_000), 25_000_000);
        assert_eq!(ticks_to_ns(u64::MAX / 2, 1_000_000_000), u64::MAX / 2);
    }
}
