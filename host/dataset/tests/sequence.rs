//! Writing and reading back a sequence, and the errors of malformed files.

use groundenc_dataset::*;
use std::path::PathBuf;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("groundenc-dataset-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn example() -> Sequence {
    Sequence {
        gpr: (0..5)
            .map(|k| GprRecord {
                time_s: 0.05 * k as f64,
                amplitudes: (0..201)
                    .map(|i| (i as f64 * 0.1 + k as f64).sin() * 12.5)
                    .collect(),
            })
            .collect(),
        imu: (0..20)
            .map(|k| ImuRecord {
                time_s: 0.005 * k as f64,
                accel_mps2: [0.1, -0.2, 9.81],
                gyro_radps: [0.001, 0.0, 0.25 * k as f64],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            })
            .collect(),
        odometry: (0..10)
            .map(|k| OdometryRecord {
                time_s: 0.01 * k as f64,
                distance_m: 0.008 * k as f64,
            })
            .collect(),
        ground_truth: (0..3)
            .map(|k| GroundTruthRecord {
                time_s: 0.1 * k as f64,
                position_m: [k as f64, 2.0, -0.5],
            })
            .collect(),
    }
}

#[test]
fn a_written_sequence_reads_back_identical() {
    let dir = scratch("roundtrip");
    let sequence = example();
    sequence.write(&dir).unwrap();
    assert_eq!(Sequence::read(&dir).unwrap(), sequence);
    let header = std::fs::read_to_string(dir.join(GPR_FILE)).unwrap();
    assert!(header.starts_with("tstamp,amp1,amp2,"));
    assert!(header.lines().next().unwrap().ends_with(",amp201"));
}

#[test]
fn malformed_rows_name_the_file_line_and_column() {
    let dir = scratch("bad");
    example().write(&dir).unwrap();
    let odom = dir.join(ODOMETRY_FILE);
    std::fs::write(&odom, "tstamp,distx\n0.0,0.0\n0.01,nan\n").unwrap();
    let e = Sequence::read(&dir).unwrap_err();
    assert!(
        matches!(
            e,
            DatasetError::NotANumber {
                line: 3,
                column: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("we_odom_meas.csv:3: column 2"));
    std::fs::write(&odom, "tstamp,distx\n0.0,0.0\n0.01\n").unwrap();
    assert!(matches!(
        Sequence::read(&dir).unwrap_err(),
        DatasetError::Columns {
            line: 3,
            found: 1,
            expected: 2,
            ..
        }
    ));
    std::fs::write(&odom, "tstamp,distx\n0.5,0.0\n0.4,0.1\n").unwrap();
    assert!(matches!(
        Sequence::read(&dir).unwrap_err(),
        DatasetError::TimeBackwards { line: 3, .. }
    ));
    std::fs::remove_file(dir.join(IMU_FILE)).unwrap();
    assert!(matches!(
        Sequence::read(&dir).unwrap_err(),
        DatasetError::Io { .. }
    ));
}
