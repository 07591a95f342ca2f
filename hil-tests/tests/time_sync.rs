//! The board's clock from the host's side, against the virtual rig's truth: a minute of
//! pings among the nominal traffic, each reply stamped by the firmware when its frame
//! leaves and read by the host's own decoder, gives the board's time to within 100 µs.

use groundenc_hil_tests::board_clock_error_after_a_minute_us;

#[test]
fn a_minute_of_pings_gives_the_boards_clock_within_100_us() {
    let error_us = board_clock_error_after_a_minute_us();
    assert!(error_us.abs() < 100.0, "{error_us:.1} µs off");
}
