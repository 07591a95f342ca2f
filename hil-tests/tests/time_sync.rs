//! The board's clock from the host's side, against the virtual rig's truth: a minute of
//! pings among the nominal traffic, each reply stamped by the firmware when its frame
//! leaves and read by the host's own decoder, gives the board's time to within 100 µs.

use groundenc_hil_tests::board_clock_after_a_minute;

#[test]
fn a_minute_of_pings_gives_the_boards_clock_within_100_us() {
    let clock = board_clock_after_a_minute();
    assert!(clock.error_us.abs() < 100.0, "{:.1} µs off", clock.error_us);
    // A fit through many exchanges, not one lucky one.
    assert!(clock.exchanges_fitted >= 8, "{clock:?}");
}
