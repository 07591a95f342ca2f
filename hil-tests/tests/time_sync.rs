//! The board's clock from the host's side, against the virtual rig's truth: a minute of
//! pings among the nominal traffic, each reply stamped by the firmware when its frame
//! leaves and read by the host's own decoder, gives the board's time to within 100 µs.

use groundenc_devices::RadarBehaviour;
use groundenc_hil_tests::{VirtualRig, CLOCK_HZ};
use groundenc_link::clock::{BoardClock, Exchange};
use groundenc_link::{LinkDecoder, LinkEvent};
use groundenc_protocol::*;

/// The host's clock is the rig's, this far ahead of the board's zero.
const HOST_AHEAD_NS: u64 = 7_250_000_000;

#[test]
fn a_minute_of_pings_gives_the_boards_clock_within_100_us() {
    let mut rig = VirtualRig::new(921_600, RadarBehaviour::Normal, vec![(0.0, 0.4)]);
    rig.command(HostMessage::Configure(Configure::default()));
    rig.command(HostMessage::Start);
    let host_ns = |rig: &VirtualRig| (rig.time_s() * 1e9) as u64 + HOST_AHEAD_NS;
    let mut decoder = LinkDecoder::new();
    let mut clock = BoardClock::new(f64::from(CLOCK_HZ));
    let mut next_ping_s = 0.1;
    while rig.time_s() < 60.0 {
        if rig.time_s() >= next_ping_s {
            let ping = Ping {
                host_send_ns: host_ns(&rig),
            };
            rig.command(HostMessage::Ping(ping));
            next_ping_s += 0.1;
        }
        rig.run_until(rig.time_s() + 20e-6, 20);
        decoder.feed(&rig.take_wire());
        while let Some(event) = decoder.next_event() {
            if let Ok(LinkEvent::Message(envelope, _)) = event {
                if let BoardMessage::TimeSync(reply) = envelope.message {
                    let frame = decoder.last_frame_len();
                    let exchange = Exchange::new(&reply, host_ns(&rig), frame, 921_600);
                    clock.observe(exchange).unwrap();
                }
            }
        }
    }
    let estimate = clock.estimate().expect("the pings were answered");
    assert!(estimate.exchanges_fitted >= 8, "{estimate:?}");
    let tick = (rig.time_s() * f64::from(CLOCK_HZ)) as u64;
    let truth_ns = tick as f64 / f64::from(CLOCK_HZ) * 1e9 + HOST_AHEAD_NS as f64;
    let error_us = (clock.host_ns(tick).unwrap() - truth_ns) / 1e3;
    assert!(error_us.abs() < 100.0, "{error_us:.1} µs off: {estimate:?}");
}
