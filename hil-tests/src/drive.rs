//! The whole rig driven by a simulated drive, and the host localizing it live over the
//! board's link (`groundenc_localizer::live`, as `groundenc live` runs on a serial port):
//! the tests and the live benchmark share it.

use std::time::Duration;

use groundenc_link::{Connector, Opened};
use groundenc_localizer::evaluate::NamedSequence;
use groundenc_localizer::live::{localize_live, LiveConfig, LiveRun};
use groundenc_localizer::Method;
use groundenc_protocol::{Configure, TraceTrigger};
use groundenc_sim::scene::Environment;
use groundenc_sim::sequence::{simulate, SequenceConfig, Simulated};
use groundenc_sim::trajectory::PathKind;
use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};

use crate::VirtualRig;

/// A drive no setting was chosen on, and the same drive as a sequence folder would hold it.
pub fn factory_l() -> (Simulated, NamedSequence) {
    let world = simulate(&SequenceConfig::new(
        Environment::Factory,
        PathKind::LShape,
        7301,
    ));
    let named = NamedSequence::of_simulated("factory-l-shape-7301", &world);
    (world, named)
}

/// Traces at 20 Hz, as the simulated rig's Noggin (the board's default is by distance).
pub fn configure() -> Configure {
    Configure {
        trace_trigger: TraceTrigger::Periodic { rate_hz: 20.0 },
        ..Configure::default()
    }
}

/// A fault, done at a time into the drive.
pub enum Fault {
    /// To the bytes the host would have had then.
    Wire(fn(&mut Vec<u8>)),
    /// The board resets.
    Reboot,
    /// The host's port goes away (a USB adapter unplugged) and comes back so much later.
    Unplug {
        /// How long it is gone, s of the drive.
        for_s: f64,
    },
}

/// Seven bytes lost in the middle of the bytes.
pub fn drop_seven_bytes(wire: &mut Vec<u8>) {
    let at = wire.len() / 2;
    wire.drain(at..(at + 7).min(wire.len()));
}

/// One bit flipped in the middle of the bytes.
// A `Fault::Wire`, whose others change the length.
#[allow(clippy::ptr_arg)]
pub fn flip_a_bit(wire: &mut Vec<u8>) {
    let at = wire.len() / 2;
    if let Some(b) = wire.get_mut(at) {
        *b ^= 0x10;
    }
}

/// A burst of 200 bytes of garbage, zeros (frame delimiters) included, in the middle.
pub fn add_garbage(wire: &mut Vec<u8>) {
    let garbage: Vec<u8> = (0..200u32).map(|i| (i * 37 % 251) as u8).collect();
    let at = wire.len() / 2;
    wire.splice(at..at, garbage);
}

/// The host's end of the rig's link: the first one, then each plugged in after an unplug
/// (waited for, as a port that reappears).
struct Replugged(tokio::sync::mpsc::UnboundedReceiver<DuplexStream>);

impl Connector for Replugged {
    type Reader = tokio::io::ReadHalf<DuplexStream>;
    type Writer = tokio::io::WriteHalf<DuplexStream>;
    async fn connect(&mut self) -> Opened<Self> {
        Ok(self.0.recv().await.map(tokio::io::split))
    }
}

/// A fresh link between the board and the host, the host's end handed to `host`.
fn plug_in(host: &tokio::sync::mpsc::UnboundedSender<DuplexStream>) -> DuplexStream {
    let (host_end, board_end) = tokio::io::duplex(64 * 1024);
    host.send(host_end)
        .expect("the host is waiting for its link");
    board_end
}

/// Serves the rig's host link, plugged in to `host`: the host's bytes go to the board and
/// the board's come back, 10 ms of virtual time a round (0.1 ms once the drive is over,
/// when `done` is told, so the stop adds little past the drive), each of `faults` done at
/// the first round at or after its time; it ends when the host hangs up.
async fn serve(
    rig: &mut VirtualRig<'_>,
    host: tokio::sync::mpsc::UnboundedSender<DuplexStream>,
    drive_s: f64,
    done: tokio::sync::oneshot::Sender<()>,
    mut faults: &[(f64, Fault)],
) {
    let mut port = Some(plug_in(&host));
    let mut unplugged_until_s = f64::NEG_INFINITY;
    let mut buf = vec![0u8; 4096];
    let mut done = Some(done);
    loop {
        if port.is_none() && rig.time_s() >= unplugged_until_s {
            port = Some(plug_in(&host));
        }
        // What the host has sent, without waiting for more.
        if let Some(p) = &mut port {
            match tokio::time::timeout(Duration::ZERO, p.read(&mut buf)).await {
                Ok(Ok(0)) | Ok(Err(_)) => return,
                Ok(Ok(n)) => rig.host_bytes(&buf[..n]),
                Err(_) => {}
            }
        }
        let round_s = if done.is_some() { 0.01 } else { 0.0001 };
        rig.run_until(rig.time_s() + round_s, 100);
        let mut wire = rig.take_wire();
        while let Some(((at_s, fault), rest)) = faults.split_first() {
            if rig.time_s() < *at_s {
                break;
            }
            match fault {
                Fault::Wire(damage) => damage(&mut wire),
                Fault::Reboot => rig.reboot(),
                Fault::Unplug { for_s } => {
                    port = None;
                    unplugged_until_s = rig.time_s() + for_s;
                }
            }
            faults = rest;
        }
        // Unplugged, what the board sends goes nowhere.
        if let Some(p) = &mut port {
            if p.write_all(&wire).await.is_err() {
                return;
            }
        }
        if rig.time_s() >= drive_s + 0.01 {
            if let Some(done) = done.take() {
                let _ = done.send(());
            }
        }
        tokio::task::yield_now().await;
    }
}

/// The drive localized live by `method` over the rig's host link, as `groundenc live`
/// does over a serial port, with `faults` done on the way; the host stops at the end of
/// the drive.
pub fn live_over(
    rig: &mut VirtualRig<'_>,
    world: &Simulated,
    method: Method<'_>,
    faults: &[(f64, Fault)],
) -> LiveRun {
    let config = LiveConfig {
        configure: configure(),
        ..LiveConfig::default()
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let (plugged_tx, plugged_rx) = tokio::sync::mpsc::unbounded_channel();
        let (done_tx, done_rx) = tokio::sync::oneshot::channel();
        let stop = async {
            let _ = done_rx.await;
        };
        let link = Replugged(plugged_rx);
        let host = localize_live(link, method, &config, stop, |_| {});
        let drive_s = world.trajectory.duration_s();
        let (live, ()) = tokio::join!(host, serve(rig, plugged_tx, drive_s, done_tx, faults));
        live.unwrap()
    })
}
