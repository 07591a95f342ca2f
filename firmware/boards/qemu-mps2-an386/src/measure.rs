//! What the measuring images (`bin/cost.rs`, `bin/stamps.rs`) share: commands handed to
//! the board as the host link would hand them, and a nominal MTi-30 message.

use groundenc_firmware::imu::{write_mtdata2, ImuReading};
use groundenc_firmware::sync::SensorSync;
use groundenc_protocol::{encode_frame, Envelope, HostMessage, MAX_FRAME_LEN};

/// Hands `message` to the board at `now`, framed as the host sends it.
pub fn command(sync: &mut SensorSync, seq: u32, message: HostMessage, now: u64) {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(&Envelope { seq, message }, &mut wire).unwrap_or(0);
    sync.on_host_bytes(&wire[..n], now);
}

/// One MTData2 message (acceleration, rate of turn, quaternion, time, status) in `out`;
/// its length.
pub fn imu_message(out: &mut [u8; 128]) -> usize {
    let imu = ImuReading {
        tick: 0,
        accel_mps2: [0.1, 0.2, 9.8],
        gyro_radps: [0.01, 0.02, 0.03],
        orientation_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
        sample_time_fine: Some(1),
        status: 3,
    };
    write_mtdata2(&imu, out)
}
