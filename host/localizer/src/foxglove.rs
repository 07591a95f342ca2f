//! A run as an MCAP file in Foxglove's well-known schemas (JSON-encoded), to be looked at
//! in Foxglove: each keyframe's pose (`/pose`, `foxglove.PoseInFrame`), the IMU as measured
//! (`/imu`, `groundenc.ImuSample`: Foxglove has no IMU schema), the B-scan of the latest
//! traces (`/gpr/bscan`, `foxglove.RawImage`, mono8), and once the run is over the smoothed
//! trajectory (`/trajectory`, `foxglove.PosesInFrame`) and the accepted loop closures as
//! links between their keyframes (`/loop_closures`, `foxglove.SceneUpdate`).
//!
//! Chunks are not compressed, so any MCAP reader takes the file without zstd or lz4.

use std::collections::{BTreeMap, VecDeque};
use std::io::{Seek, Write};
use std::path::Path;

use base64::Engine;
use serde_json::{json, Value};

use crate::ate::StampedPose;
use crate::localizer::{ClosureStatus, Run};
use crate::measurement::Measurement;

/// Traces in a B-scan image.
pub const BSCAN_TRACES: usize = 256;

/// A B-scan image is published every this many traces.
pub const BSCAN_EVERY_TRACES: usize = 64;

/// The frame every pose is in: the localizer's navigation frame (z up).
pub const FRAME_ID: &str = "map";

/// Why the MCAP file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    /// The file could not be created.
    #[error("cannot create {path}")]
    Create {
        /// The file.
        path: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// Writing it failed.
    #[error("cannot write the MCAP file")]
    Write(#[from] mcap::McapError),
}

/// The topics, each with its schema's name and its JSON Schema.
#[derive(Debug, Clone, Copy)]
enum Topic {
    Pose,
    Imu,
    BScan,
    Trajectory,
    LoopClosures,
}

impl Topic {
    const ALL: [Topic; 5] = [
        Topic::Pose,
        Topic::Imu,
        Topic::BScan,
        Topic::Trajectory,
        Topic::LoopClosures,
    ];

    fn name(self) -> &'static str {
        match self {
            Topic::Pose => "/pose",
            Topic::Imu => "/imu",
            Topic::BScan => "/gpr/bscan",
            Topic::Trajectory => "/trajectory",
            Topic::LoopClosures => "/loop_closures",
        }
    }

    fn schema_name(self) -> &'static str {
        match self {
            Topic::Pose => "foxglove.PoseInFrame",
            Topic::Imu => "groundenc.ImuSample",
            Topic::BScan => "foxglove.RawImage",
            Topic::Trajectory => "foxglove.PosesInFrame",
            Topic::LoopClosures => "foxglove.SceneUpdate",
        }
    }

    fn schema(self) -> Value {
        let number = json!({"type": "number"});
        let integer = json!({"type": "integer", "minimum": 0});
        let object = |properties: Value| json!({"type": "object", "properties": properties});
        let array = |items: Value| json!({"type": "array", "items": items});
        let time = object(json!({"sec": integer, "nsec": integer}));
        let vector3 = object(json!({"x": number, "y": number, "z": number}));
        let quaternion = object(json!({"x": number, "y": number, "z": number, "w": number}));
        let pose = object(json!({"position": vector3, "orientation": quaternion}));
        let frame_id = json!({"type": "string"});
        let mut schema = match self {
            Topic::Pose => object(json!({"timestamp": time, "frame_id": frame_id, "pose": pose})),
            Topic::Imu => object(json!({
                "timestamp": time,
                "accel_mps2": array(number.clone()),
                "gyro_radps": array(number.clone()),
                "orientation_wxyz": {"type": ["array", "null"], "items": number},
            })),
            Topic::BScan => object(json!({
                "timestamp": time,
                "frame_id": frame_id,
                "width": integer,
                "height": integer,
                "encoding": {"type": "string"},
                "step": integer,
                "data": {"type": "string", "contentEncoding": "base64"},
            })),
            Topic::Trajectory => object(json!({
                "timestamp": time,
                "frame_id": frame_id,
                "poses": array(pose),
            })),
            Topic::LoopClosures => {
                let color = object(json!({"r": number, "g": number, "b": number, "a": number}));
                let line = object(json!({
                    "type": integer,
                    "pose": pose,
                    "thickness": number,
                    "scale_invariant": {"type": "boolean"},
                    "points": array(vector3),
                    "color": color,
                    "colors": array(color.clone()),
                    "indices": array(integer.clone()),
                }));
                let entity = object(json!({
                    "timestamp": time,
                    "frame_id": frame_id,
                    "id": {"type": "string"},
                    "lifetime": time,
                    "frame_locked": {"type": "boolean"},
                    "lines": array(line),
                }));
                object(json!({"deletions": array(json!({})), "entities": array(entity)}))
            }
        };
        schema["title"] = json!(self.schema_name());
        schema
    }
}

/// Writes a finished run to `path`: the measurements it took, each keyframe's smoothed pose,
/// the trajectory and the closures.
pub fn write_run(
    path: &Path,
    measurements: impl IntoIterator<Item = Measurement>,
    run: &Run,
) -> Result<(), McapLogError> {
    let mut log = McapLog::create(path)?;
    for m in measurements {
        log.measurement(&m)?;
    }
    for pose in &run.poses {
        log.pose(pose)?;
    }
    log.finish(run)
}

/// An MCAP file being written as a run goes.
pub struct McapLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: [u16; Topic::ALL.len()],
    sequence: u32,
    bscan: VecDeque<Vec<f64>>,
    traces: usize,
    latest_time_s: f64,
}

impl McapLog<std::io::BufWriter<std::fs::File>> {
    /// A new file at `path`.
    pub fn create(path: &Path) -> Result<Self, McapLogError> {
        let file = std::fs::File::create(path).map_err(|source| McapLogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(std::io::BufWriter::new(file))
    }
}

impl<W: Write + Seek> McapLog<W> {
    /// A log into `sink`, its topics declared.
    pub fn new(sink: W) -> Result<Self, McapLogError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(sink)?;
        let mut channels = [0; Topic::ALL.len()];
        for (channel, topic) in channels.iter_mut().zip(Topic::ALL) {
            let schema = topic.schema().to_string();
            let schema_id =
                writer.add_schema(topic.schema_name(), "jsonschema", schema.as_bytes())?;
            *channel = writer.add_channel(schema_id, topic.name(), "json", &BTreeMap::new())?;
        }
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            bscan: VecDeque::new(),
            traces: 0,
            latest_time_s: 0.0,
        })
    }

    /// One measurement: an IMU sample as it is, a trace into the B-scan (the wheel is in the
    /// poses).
    pub fn measurement(&mut self, m: &Measurement) -> Result<(), McapLogError> {
        match m {
            Measurement::Imu {
                time_s,
                accel_mps2,
                gyro_radps,
                orientation_wxyz,
            } => self.write(
                Topic::Imu,
                *time_s,
                &json!({
                    "timestamp": stamp(*time_s),
                    "accel_mps2": accel_mps2,
                    "gyro_radps": gyro_radps,
                    "orientation_wxyz": orientation_wxyz,
                }),
            ),
            Measurement::Trace { time_s, samples } => self.trace(*time_s, samples),
            Measurement::Wheel { .. } => Ok(()),
        }
    }

    /// A keyframe's pose.
    pub fn pose(&mut self, pose: &StampedPose) -> Result<(), McapLogError> {
        let message = json!({
            "timestamp": stamp(pose.time_s),
            "frame_id": FRAME_ID,
            "pose": pose_json(pose),
        });
        self.write(Topic::Pose, pose.time_s, &message)
    }

    /// The smoothed trajectory and its accepted loop closures, and the file closed.
    pub fn finish(mut self, run: &Run) -> Result<(), McapLogError> {
        let end_s = run.poses.last().map_or(self.latest_time_s, |p| p.time_s);
        let trajectory = json!({
            "timestamp": stamp(end_s),
            "frame_id": FRAME_ID,
            "poses": run.poses.iter().map(pose_json).collect::<Vec<_>>(),
        });
        self.write(Topic::Trajectory, end_s, &trajectory)?;
        let point = |k: usize| {
            run.poses.get(k).map(|p| {
                let t = p.position_m;
                json!({"x": t.x, "y": t.y, "z": t.z})
            })
        };
        let points: Vec<Value> = run
            .closures
            .iter()
            .filter(|c| c.status == ClosureStatus::Accepted)
            .filter_map(|c| Some([point(c.keyframes[0])?, point(c.keyframes[1])?]))
            .flatten()
            .collect();
        let identity = json!({
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        });
        let closures = json!({
            "deletions": [],
            "entities": [{
                "timestamp": stamp(end_s),
                "frame_id": FRAME_ID,
                "id": "loop_closures",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": false,
                // LINE_LIST: each pair of points a closure's link.
                "lines": [{
                    "type": 2,
                    "pose": identity,
                    "thickness": 0.03,
                    "scale_invariant": false,
                    "points": points,
                    "color": {"r": 0.1, "g": 0.8, "b": 0.3, "a": 1.0},
                    "colors": [],
                    "indices": [],
                }],
            }],
        });
        self.write(Topic::LoopClosures, end_s, &closures)?;
        self.writer.finish()?;
        Ok(())
    }

    /// A trace into the B-scan, published every [`BSCAN_EVERY_TRACES`].
    fn trace(&mut self, time_s: f64, samples: &[f64]) -> Result<(), McapLogError> {
        self.bscan.push_back(samples.to_vec());
        if self.bscan.len() > BSCAN_TRACES {
            self.bscan.pop_front();
        }
        self.traces += 1;
        if self.traces % BSCAN_EVERY_TRACES != 0 {
            return Ok(());
        }
        let (width, height) = (
            self.bscan.len(),
            self.bscan.iter().map(Vec::len).min().unwrap_or(0),
        );
        let peak = self
            .bscan
            .iter()
            .flat_map(|t| t[..height].iter())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 { 127.0 / peak } else { 0.0 };
        // Rows are samples (depth, down), columns traces (along track, oldest left).
        let mut pixels = Vec::with_capacity(width * height);
        for row in 0..height {
            pixels.extend(
                self.bscan
                    .iter()
                    .map(|t| (128.0 + scale * t[row]).clamp(0.0, 255.0) as u8),
            );
        }
        let message = json!({
            "timestamp": stamp(time_s),
            "frame_id": "gpr",
            "width": width,
            "height": height,
            "encoding": "mono8",
            "step": width,
            "data": base64::engine::general_purpose::STANDARD.encode(&pixels),
        });
        self.write(Topic::BScan, time_s, &message)
    }

    fn write(&mut self, topic: Topic, time_s: f64, message: &Value) -> Result<(), McapLogError> {
        self.latest_time_s = self.latest_time_s.max(time_s);
        let ns = nanoseconds(time_s);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic as usize],
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, message.to_string().as_bytes())?;
        Ok(())
    }
}

/// Seconds as MCAP's nanoseconds (a time before zero, or not finite, as zero).
fn nanoseconds(time_s: f64) -> u64 {
    if time_s.is_finite() && time_s > 0.0 {
        (time_s * 1e9).round() as u64
    } else {
        0
    }
}

/// Seconds as Foxglove's `{sec, nsec}`.
fn stamp(time_s: f64) -> Value {
    let ns = nanoseconds(time_s);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn pose_json(pose: &StampedPose) -> Value {
    let (t, q) = (pose.position_m, pose.rotation);
    json!({
        "position": {"x": t.x, "y": t.y, "z": t.z},
        "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    })
}
