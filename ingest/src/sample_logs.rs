//! The bimodal sample task as teleoperation logs: one ROS 2 MCAP file per demonstration, with the
//! topics at different rates and jittered timestamps, as a real recorder would write them.
//!
//! - `/robot/joint_states` (`sensor_msgs/msg/JointState`, joints `x`, `y`) at 50 Hz: the agent's
//!   position, moving continuously between the task's 10 Hz steps;
//! - `/robot/command` (`std_msgs/msg/Float64MultiArray`, the target `[x, y]`) at 20 Hz;
//! - `/camera/image/compressed` (`sensor_msgs/msg/CompressedImage`, PNG) at 10 Hz.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use dpdata_core::rng::Rng;
use dpdata_media::images::encode_png;
use dpdata_tasks::sample_task::{Demo, SampleTask, FPS, IMAGE_SIZE};
use mcap::records::MessageHeader;
use rayon::prelude::*;

use crate::{Error, Result};

/// The state topic.
pub const STATE_TOPIC: &str = "/robot/joint_states";
/// The command (action) topic.
pub const COMMAND_TOPIC: &str = "/robot/command";
/// The camera topic.
pub const CAMERA_TOPIC: &str = "/camera/image/compressed";
/// Publication rates, Hz: state, command, camera.
pub const RATES: [u32; 3] = [50, 20, 10];
/// The largest timestamp jitter, ns.
const JITTER_NS: f64 = 2_000_000.0;

const SEPARATOR: &str =
    "================================================================================\n";
const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

fn joint_state_definition() -> String {
    format!("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n{SEPARATOR}{HEADER}{SEPARATOR}{TIME}")
}

fn command_definition() -> String {
    format!("std_msgs/MultiArrayLayout layout\nfloat64[] data\n{SEPARATOR}MSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n{SEPARATOR}MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n")
}

fn image_definition() -> String {
    format!(
        "std_msgs/Header header\nstring format\nuint8[] data\n{SEPARATOR}{HEADER}{SEPARATOR}{TIME}"
    )
}

/// A little-endian CDR message being written (alignment counted after the 4-byte header).
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Cdr {
        Cdr(vec![0, 1, 0, 0])
    }
    fn align(&mut self, size: usize) {
        while !(self.0.len() - 4).is_multiple_of(size) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend(v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.0.extend(v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
    }
    fn f64s(&mut self, values: &[f64]) {
        self.u32(values.len() as u32);
        if !values.is_empty() {
            self.align(8);
        }
        values.iter().for_each(|v| self.0.extend(v.to_le_bytes()));
    }
    fn header(&mut self, stamp_ns: u64, frame: &str) {
        self.i32((stamp_ns / 1_000_000_000) as i32);
        self.u32((stamp_ns % 1_000_000_000) as u32);
        self.string(frame);
    }
}

/// The agent position at `t` steps into the demo (between steps it moves linearly).
fn position_at(demo: &Demo, t: f64) -> [f64; 2] {
    let last = demo.states.len() - 1;
    let step = (t.floor().max(0.0) as usize).min(last);
    let next = (step + 1).min(last);
    let f = (t - step as f64).clamp(0.0, 1.0);
    let (a, b) = (demo.states[step], demo.states[next]);
    [
        f64::from(a[0]) + f * f64::from(b[0] - a[0]),
        f64::from(a[1]) + f * f64::from(b[1] - a[1]),
    ]
}

/// Writes demonstration `index` to `path` (through a temporary file); returns the message count.
pub fn write_demo(
    path: &Path,
    task: &SampleTask,
    demo: &Demo,
    index: usize,
    seed: u64,
) -> Result<u64> {
    let fail = |e: mcap::McapError| Error::input(path, format!("writing MCAP: {e}"));
    let partial = path.with_extension("mcap.partial");
    let file = File::create(&partial).map_err(|e| Error::input(&partial, e.to_string()))?;
    let mut writer = mcap::WriteOptions::new()
        .profile("ros2")
        .library("dpdata sample-data")
        .create(BufWriter::new(file))
        .map_err(fail)?;
    let no_metadata = BTreeMap::new();
    let mut channel = |topic: &str, name: &str, definition: String| -> Result<u16> {
        let schema = writer
            .add_schema(name, "ros2msg", definition.as_bytes())
            .map_err(fail)?;
        writer
            .add_channel(schema, topic, "cdr", &no_metadata)
            .map_err(fail)
    };
    let channels = [
        channel(
            STATE_TOPIC,
            "sensor_msgs/msg/JointState",
            joint_state_definition(),
        )?,
        channel(
            COMMAND_TOPIC,
            "std_msgs/msg/Float64MultiArray",
            command_definition(),
        )?,
        channel(
            CAMERA_TOPIC,
            "sensor_msgs/msg/CompressedImage",
            image_definition(),
        )?,
    ];
    let mut rng = Rng::new(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let start_ns: u64 = 1_700_000_000_000_000_000 + index as u64 * 1_000_000_000_000;
    let duration_steps = demo.states.len() as f64;
    // Every message of the demo, then written in log-time order.
    let mut messages: Vec<(u64, usize, u64, Vec<u8>)> = Vec::new();
    for (stream, rate) in RATES.iter().enumerate() {
        let count = (duration_steps * f64::from(*rate) / f64::from(FPS)).floor() as usize;
        for k in 0..count {
            let nominal_ns = k as u64 * 1_000_000_000 / u64::from(*rate);
            let t_steps = nominal_ns as f64 * 1e-9 * f64::from(FPS);
            let mut cdr = Cdr::new();
            let stamp = start_ns + nominal_ns;
            match stream {
                0 => {
                    let p = position_at(demo, t_steps);
                    let ahead = position_at(demo, t_steps + 0.01);
                    // Finite difference over a hundredth of a step.
                    let per_second = 100.0 * f64::from(FPS);
                    let velocity = [
                        (ahead[0] - p[0]) * per_second,
                        (ahead[1] - p[1]) * per_second,
                    ];
                    cdr.header(stamp, "world");
                    cdr.u32(2);
                    cdr.string("x");
                    cdr.string("y");
                    cdr.f64s(&p);
                    cdr.f64s(&velocity);
                    cdr.f64s(&[]);
                }
                1 => {
                    let step = (t_steps.floor() as usize).min(demo.actions.len() - 1);
                    let target = demo.actions[step];
                    cdr.u32(0);
                    cdr.u32(0);
                    cdr.f64s(&[f64::from(target[0]), f64::from(target[1])]);
                }
                _ => {
                    let png = encode_png(
                        &task.render(position_at(demo, t_steps)),
                        IMAGE_SIZE,
                        IMAGE_SIZE,
                        3,
                    )?;
                    cdr.header(stamp, "camera");
                    cdr.string("png");
                    cdr.u32(png.len() as u32);
                    cdr.0.extend(png);
                }
            }
            let jitter = (rng.range(0.0, JITTER_NS)) as u64;
            messages.push((stamp + jitter, stream, k as u64, cdr.0));
        }
    }
    messages.sort_by_key(|(t, stream, _, _)| (*t, *stream));
    for (log_time, stream, sequence, data) in &messages {
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channels[*stream],
                    sequence: *sequence as u32,
                    log_time: *log_time,
                    publish_time: log_time - 500_000,
                },
                data,
            )
            .map_err(fail)?;
    }
    writer.finish().map_err(fail)?;
    drop(writer);
    std::fs::rename(&partial, path).map_err(|e| Error::input(path, e.to_string()))?;
    Ok(messages.len() as u64)
}

/// Writes every demonstration, each camera frame drawn in its scene, into `folder` as
/// `episode_000000.mcap`, ... (in parallel); returns the total message count.
pub fn write_demos(folder: &Path, demos: &[(SampleTask, Demo)], seed: u64) -> Result<u64> {
    demos
        .par_iter()
        .enumerate()
        .map(|(index, (scene, demo))| {
            let path = folder.join(format!("episode_{index:06}.mcap"));
            write_demo(&path, scene, demo, index, seed)
        })
        .try_reduce(|| 0, |a, b| Ok(a + b))
}
