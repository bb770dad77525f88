//! The smoke run of the fuzz targets on stable (`make test`; the long runs are `cargo fuzz`, see the
//! README): every seed (the sample task's log, the hostile definitions, handmade ROS 1 and JSON
//! messages, the regression inputs under `ingest/tests/hostile/`, and the shared fixtures' MCAP files
//! when present) and 3,000 seeded mutations of them per target, through the readers in
//! `dpdata_ingest::hostile`. No input may panic, and none may make the process hold more than
//! [`ALLOCATION_BOUND`] at once. With `DPDATA_FUZZ_CORPUS=DIR`, each target's seeds are written to
//! `DIR/TARGET/` (the `cargo fuzz` corpora).
// A global allocator that counts is the one way to measure what an input makes the process allocate.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use dpdata_core::rng::Rng;
use dpdata_ingest::hostile::{self, Outcome};
use dpdata_tasks::sample_task::SampleTask;

/// The most one input may make the process hold at once (the readers' own bound is 64 MiB per
/// record for small files).
const ALLOCATION_BOUND: usize = 256 << 20;

/// Mutations per target.
const MUTATIONS: usize = 3000;

/// Counts the bytes allocated and the most held at once.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is passed to the system allocator unchanged; only counters are updated.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let ptr = unsafe { System.alloc(layout) };
        if !ptr.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let new = unsafe { System.realloc(ptr, layout, new_size) };
        if !new.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
            let live = LIVE.fetch_add(new_size, Ordering::Relaxed) + new_size;
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        new
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// One target at a time, so the peak belongs to one input.
static SERIAL: Mutex<()> = Mutex::new(());

type Reader = fn(&[u8]) -> Result<Outcome, String>;

/// What a run over one target saw.
#[derive(Debug, Default)]
struct Tally {
    inputs: usize,
    refused: usize,
    decoded: u64,
    peak: usize,
}

/// Runs `reader` on every seed and on [`MUTATIONS`] mutations of them; a panic or an allocation over
/// the bound fails the test after the input is written where the message says.
fn smoke(target: &str, reader: Reader, seeds: &[Vec<u8>]) -> Tally {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    assert!(!seeds.is_empty(), "{target}: no seeds");
    if let Some(corpus) = std::env::var_os("DPDATA_FUZZ_CORPUS") {
        let folder = Path::new(&corpus).join(target);
        std::fs::create_dir_all(&folder).expect("corpus folder");
        for (i, seed) in seeds.iter().enumerate() {
            std::fs::write(folder.join(format!("seed-{i:04}")), seed).expect("write a seed");
        }
    }
    let mut rng = Rng::new(0x5eed ^ target.len() as u64);
    let mut tally = Tally::default();
    let mutations = (0..MUTATIONS).map(|_| {
        let seed = &seeds[(rng.next_u64() % seeds.len() as u64) as usize];
        let donor = &seeds[(rng.next_u64() % seeds.len() as u64) as usize];
        hostile::mutate(seed, donor, &mut rng)
    });
    let inputs: Vec<Vec<u8>> = seeds.iter().cloned().chain(mutations).collect();
    for (index, input) in inputs.iter().enumerate() {
        let base = LIVE.load(Ordering::Relaxed);
        PEAK.store(base, Ordering::Relaxed);
        let result = std::panic::catch_unwind(|| reader(input));
        let held = PEAK.load(Ordering::Relaxed).saturating_sub(base);
        let keep = |why: &str| -> ! {
            let path = std::env::temp_dir().join(format!("dpdata-hostile-{target}-{index}.bin"));
            let _ = std::fs::write(&path, input);
            panic!(
                "{target}: input {index} {why}; saved to {} (add it under ingest/tests/hostile/{target}/)",
                path.display()
            )
        };
        match result {
            Err(_) => keep("panicked"),
            Ok(_) if held > ALLOCATION_BOUND => keep(&format!(
                "held {held} bytes at once (bound {ALLOCATION_BOUND})"
            )),
            Ok(Ok(outcome)) => tally.decoded += outcome.decoded,
            Ok(Err(_)) => tally.refused += 1,
        }
        tally.inputs += 1;
        tally.peak = tally.peak.max(held);
    }
    eprintln!(
        "{target}: {} inputs, {} refused, {} decoded, peak {} KiB",
        tally.inputs,
        tally.refused,
        tally.decoded,
        tally.peak >> 10
    );
    tally
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn fixtures() -> Option<PathBuf> {
    let path = std::env::var_os("DPDATA_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("../shared/fixtures"));
    path.is_dir().then_some(path)
}

/// Every file under `folder` (sorted), when it exists.
fn files_under(folder: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut pending = vec![folder.to_path_buf()];
    while let Some(dir) = pending.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                pending.push(path);
            } else {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

/// The crash inputs found so far for `target`, kept as regression files.
fn regressions(target: &str) -> Vec<Vec<u8>> {
    files_under(&workspace().join("ingest/tests/hostile").join(target))
        .iter()
        .map(|p| std::fs::read(p).expect("read a regression file"))
        .collect()
}

/// The sample task's first demonstration as an MCAP log.
fn sample_log() -> Vec<u8> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("episode_000000.mcap");
    let task = SampleTask::default();
    let demo = task.demos(1, 7).remove(0);
    dpdata_ingest::sample_logs::write_demo(&path, &task, &demo, 0, 7).expect("sample log");
    std::fs::read(&path).expect("read the sample log")
}

/// The messages of an MCAP log with their definitions, as [`hostile::ros_message`] inputs.
fn ros_messages_of(log: &[u8]) -> Vec<Vec<u8>> {
    let mut seeds = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    dpdata_ingest::source::mcap::read_stream(
        std::io::Cursor::new(log),
        log.len() as u64,
        Path::new("log"),
        |c, m| {
            if let Some(schema) = &c.schema {
                if seen.insert(c.id) {
                    let text = String::from_utf8_lossy(&schema.data);
                    seeds.push(hostile::with_definition(0, &text, m.data));
                }
            }
            Ok(())
        },
    )
    .expect("read the sample log");
    seeds
}

/// A ROS 1 `Header header, float64[] position` message and its definition.
fn ros1_joint_state() -> (String, Vec<u8>) {
    let definition = "Header header\nstring[] name\nfloat64[] position\n===\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n";
    let mut payload = Vec::new();
    payload.extend(7u32.to_le_bytes());
    payload.extend(1_700_000_000u32.to_le_bytes());
    payload.extend(500u32.to_le_bytes());
    payload.extend(4u32.to_le_bytes());
    payload.extend(b"base");
    payload.extend(2u32.to_le_bytes());
    for name in [&b"j1"[..], b"j2"] {
        payload.extend((name.len() as u32).to_le_bytes());
        payload.extend(name);
    }
    payload.extend(2u32.to_le_bytes());
    payload.extend(0.5f64.to_le_bytes());
    payload.extend((-1.25f64).to_le_bytes());
    (definition.into(), payload)
}

/// Payloads every hostile definition is tried with: empty, zeros, a lying count, random bytes.
fn hostile_payloads() -> Vec<Vec<u8>> {
    let mut rng = Rng::new(11);
    vec![
        vec![0, 1, 0, 0],
        vec![0; 256],
        [&[0u8, 1, 0, 0][..], &[0xff; 8]].concat(),
        (0..512).map(|_| rng.next_u64() as u8).collect(),
    ]
}

fn ros_seeds() -> Vec<Vec<u8>> {
    let mut seeds = ros_messages_of(&sample_log());
    let (definition, payload) = ros1_joint_state();
    seeds.push(hostile::with_definition(1, &definition, &payload));
    for (_, definition) in hostile::hostile_definitions() {
        for payload in hostile_payloads() {
            seeds.push(hostile::with_definition(0, &definition, &payload));
            seeds.push(hostile::with_definition(1, &definition, &payload));
        }
    }
    seeds.extend(regressions("ros_message"));
    seeds
}

#[test]
fn mcap_reader_survives_hostile_files() {
    let mut seeds = vec![sample_log()];
    if let Some(fixtures) = fixtures() {
        let conformance = files_under(&fixtures.join("mcap-conformance"));
        seeds.extend(
            conformance
                .iter()
                .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                .step_by(8)
                .map(|p| std::fs::read(p).expect("read a fixture")),
        );
    }
    seeds.extend(regressions("mcap"));
    let tally = smoke("mcap", hostile::mcap, &seeds);
    assert!(
        tally.decoded > 0,
        "no message of any seed decoded: {tally:?}"
    );
    assert!(tally.refused > 0, "no mutation was refused: {tally:?}");
}

#[test]
fn ros_decoders_survive_hostile_definitions_and_payloads() {
    let seeds = ros_seeds();
    let tally = smoke("ros_message", hostile::ros_message, &seeds);
    assert!(tally.decoded > 0, "{tally:?}");
    assert!(tally.refused > 0, "{tally:?}");
}

#[test]
fn hostile_definitions_are_refused_or_decoded_within_bounds() {
    // The classes whose messages no payload here can satisfy: refused when compiled, or every decode
    // refused (quickly: the diamond's 2^40 leaves are never walked past the bytes there are).
    for (name, definition) in &hostile::hostile_definitions()[..4] {
        for payload in hostile_payloads() {
            for tag in [0u8, 1] {
                let input = hostile::with_definition(tag, definition, &payload);
                if let Ok(outcome) = hostile::ros_message(&input) {
                    assert_eq!(outcome.decoded, 0, "{name}: {outcome:?}");
                }
            }
        }
    }
    let deep = &hostile::hostile_definitions()[1].1;
    let error = hostile::ros_message(&hostile::with_definition(0, deep, &[0, 1, 0, 0]))
        .expect_err("a chain of 20,000 types is refused");
    assert!(
        error.contains("nest more than 64 deep") && error.contains("fuzz_msgs/C0"),
        "{error}"
    );
    let empty = &hostile::hostile_definitions()[5].1;
    let error = hostile::ros_message(&hostile::with_definition(1, empty, &[]))
        .expect_err("an array of a ROS 1 empty type is refused");
    assert!(error.contains("no bytes"), "{error}");
}

#[test]
fn definition_parser_survives_hostile_text() {
    let mut seeds: Vec<Vec<u8>> = hostile::hostile_definitions()
        .into_iter()
        .map(|(_, d)| d.into_bytes())
        .collect();
    seeds.push(ros1_joint_state().0.into_bytes());
    seeds.extend(regressions("definition"));
    let tally = smoke("definition", hostile::definition, &seeds);
    assert!(tally.decoded > 0, "{tally:?}");
}

#[test]
fn json_decoder_survives_hostile_messages() {
    let deep = format!("{}1{}", "[".repeat(200), "]".repeat(200));
    let mut seeds: Vec<Vec<u8>> = [
        (
            "position",
            r#"{"position": [0.5, 1.5], "name": ["a", "b"]}"#,
        ),
        (
            "pose.position{x,y}",
            r#"{"pose": {"position": {"x": 1, "y": 2}}}"#,
        ),
        ("a[1]", r#"{"a": [1, 2, 3]}"#),
        ("deep", deep.as_str()),
    ]
    .iter()
    .map(|(path, message)| {
        [
            hostile::prefixed(path.as_bytes()),
            message.as_bytes().to_vec(),
        ]
        .concat()
    })
    .collect();
    seeds.extend(regressions("json_message"));
    let tally = smoke("json_message", hostile::json_message, &seeds);
    assert!(tally.decoded > 0, "{tally:?}");
}

#[test]
fn bag_batch_decoder_survives_hostile_batches() {
    let (definition, payload) = ros1_joint_state();
    let messages: Vec<u8> = [
        hostile::prefixed(&payload),
        hostile::prefixed(&payload[..20]),
    ]
    .concat();
    let mut seeds = vec![hostile::with_definition(1, &definition, &messages)];
    seeds.extend(ros_seeds().iter().map(|ros| {
        // A ROS message input becomes a one-message batch of the same connection.
        let (tag, rest) = ros.split_first().expect("tag");
        let length = u32::from_le_bytes(rest[..4].try_into().expect("length")) as usize;
        let (definition, payload) = rest[4..].split_at(length.min(rest.len() - 4));
        [
            &[*tag][..],
            &hostile::prefixed(definition),
            &hostile::prefixed(payload),
        ]
        .concat()
    }));
    seeds.extend(regressions("bag_batch"));
    let tally = smoke("bag_batch", hostile::bag_batch, &seeds);
    assert!(tally.decoded > 0, "{tally:?}");
}

/// A folder reader's smoke run: the first `template_seeds` seeds (the template's own files) read
/// back as `(read, decoded)`, every regression file is refused with an error containing `refusal`,
/// then the mutations of them all.
fn folder_smoke(
    target: &str,
    reader: Reader,
    mut seeds: Vec<Vec<u8>>,
    (template_seeds, template_reads): (usize, (u64, u64)),
    refusal: &str,
) {
    for seed in &seeds[..template_seeds] {
        let outcome = reader(seed).expect("the template reads");
        assert_eq!((outcome.read, outcome.decoded), template_reads);
    }
    for regression in regressions(target) {
        let error = reader(&regression).expect_err("a regression file is refused");
        assert!(error.contains(refusal), "{error}");
        seeds.push(regression);
    }
    let tally = smoke(target, reader, &seeds);
    assert!(tally.refused > 0, "no mutation was refused: {tally:?}");
}

/// AV1 in MP4 through the in-process decoder: dpdata's own encoder's output (8 frames of 64x64,
/// FFmpeg's libsvtav1 at LeRobot's settings) decodes whole, and its mutations end in frames or an
/// error, never a panic or an allocation past the bound.
#[test]
fn av1_video_decoder_survives_hostile_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("seed.mp4");
    let side = hostile::AV1_SIDE;
    let frames: Vec<Vec<u8>> = (0..8u32)
        .map(|i| {
            let pixels: Vec<u8> = (0..side * side * 3)
                .map(|p| ((p * 7 + i * 31) % 251) as u8)
                .collect();
            dpdata_media::images::encode_png(&pixels, side, side, 3).expect("png")
        })
        .collect();
    let settings = dpdata_media::video::VideoSettings::default();
    let mut encoder = dpdata_media::video::StreamEncoder::start(&file, (side, side), 10, &settings)
        .expect("FFmpeg's encoder (make test installs it)");
    encoder.push(&frames).expect("encode");
    encoder.finish().expect("finish");
    let seed = std::fs::read(&file).expect("read the seed");
    let outcome = hostile::av1_video(&seed).expect("the seed decodes in the process");
    assert_eq!((outcome.read, outcome.decoded), (8, 8));
    let tally = smoke("av1_video", hostile::av1_video, &[seed]);
    assert!(tally.refused > 0, "no mutation was refused: {tally:?}");
}

#[test]
fn lerobot_reader_survives_hostile_files() {
    let template = hostile::lerobot_template();
    let mut seeds = template.seeds();
    assert!(seeds.len() >= 5, "{} template files", seeds.len());
    let template_seeds = seeds.len();
    if let Some(fixtures) = fixtures() {
        // Real LeRobot metadata in place of the template's.
        for info in files_under(&fixtures.join("lerobot"))
            .iter()
            .filter(|p| p.ends_with("meta/info.json"))
        {
            let bytes = std::fs::read(info).expect("read a fixture");
            seeds.extend(template.seed_at("meta/info.json", &bytes));
        }
    }
    let reads = (template_seeds, (2, 10));
    folder_smoke(
        "lerobot",
        hostile::lerobot,
        seeds,
        reads,
        "meta/info.json: ",
    );
}

/// The JSON pointers of every leaf of `value` (an array counts once, by its first element, and as a
/// whole), and of every object member (for its removal).
fn json_leaves(value: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    match value {
        serde_json::Value::Object(members) => {
            for (key, member) in members {
                let key = key.replace('~', "~0").replace('/', "~1");
                let here = format!("{at}/{key}");
                out.push(here.clone());
                json_leaves(member, &here, out);
            }
        }
        serde_json::Value::Array(items) => {
            if let Some(first) = items.first() {
                json_leaves(first, &format!("{at}/0"), out);
            }
        }
        _ => {}
    }
}

/// JSON mutated by structure: each leaf and member of the document `text` replaced, one at a
/// time, by each of a few hostile values, and each object member removed.
fn json_variants(text: &[u8]) -> Vec<Vec<u8>> {
    let Ok(root) = serde_json::from_slice::<serde_json::Value>(text) else {
        return Vec::new();
    };
    let hostile = [
        serde_json::json!(0),
        serde_json::json!(-1),
        serde_json::json!(u64::MAX),
        serde_json::json!(1e300),
        serde_json::json!(""),
        serde_json::json!("../../../etc/passwd"),
        serde_json::json!([]),
        serde_json::json!({}),
        serde_json::Value::Null,
    ];
    let mut pointers = Vec::new();
    json_leaves(&root, "", &mut pointers);
    let mut out = Vec::new();
    for pointer in &pointers {
        for value in &hostile {
            let mut variant = root.clone();
            if let Some(slot) = variant.pointer_mut(pointer) {
                *slot = value.clone();
                out.push(serde_json::to_vec(&variant).expect("json"));
            }
        }
        let (parent, key) = pointer.rsplit_once('/').expect("a pointer");
        let mut variant = root.clone();
        if let Some(serde_json::Value::Object(members)) = variant.pointer_mut(parent) {
            members.remove(&key.replace("~1", "/").replace("~0", "~"));
            out.push(serde_json::to_vec(&variant).expect("json"));
        }
    }
    out
}

#[test]
fn lerobot_check_survives_hostile_files() {
    let template = hostile::lerobot_template();
    let mut seeds = template.seeds();
    let reads = (seeds.len(), (2, 10));
    // The template's JSON metadata mutated by structure, beside the byte mutations.
    for file in ["meta/info.json", "meta/stats.json"] {
        let original = template.file(file).expect("a template file");
        let variants = json_variants(original);
        assert!(variants.len() > 50, "{file}: {} variants", variants.len());
        // At most about 400 a file, spread over the document.
        let stride = variants.len().div_ceil(400);
        seeds.extend(
            variants
                .iter()
                .step_by(stride)
                .filter_map(|v| template.seed_at(file, v)),
        );
    }
    folder_smoke(
        "lerobot_check",
        hostile::lerobot_check,
        seeds,
        reads,
        "parquet footer: ",
    );
}

/// Configs: the presets, and one that maps the template (planned: 2 episodes of 5 frames, each cut
/// into 5 + (To - 1) + (Ta - 1) - Tp + 1 = 4 rows), byte-mutated; each is planned or refused.
#[test]
fn config_planning_survives_hostile_files() {
    let template = b"[features.\"observation.state\"]\narray = \"observation.state\"\n\
        [features.action]\narray = \"action\"\n\
        [chunks]\nobs_horizon = 2\npred_horizon = 4\naction_horizon = 2\n"
        .to_vec();
    let planned = hostile::config(&template).expect("the template's config plans");
    assert_eq!((planned.read, planned.decoded), (2, 8));
    // By structure too: each of the template's numbers replaced by an extreme.
    let text = String::from_utf8(template.clone()).expect("utf-8");
    let mut seeds = vec![template];
    for key in ["obs_horizon = 2", "pred_horizon = 4", "action_horizon = 2"] {
        let name = key.split(' ').next().expect("key");
        for value in ["0", "-1", "4294967296", "9223372036854775807", "1e12", "[]"] {
            seeds.push(text.replace(key, &format!("{name} = {value}")).into_bytes());
        }
    }
    for preset in files_under(&workspace().join("presets")) {
        seeds.push(std::fs::read(&preset).expect("read a preset"));
    }
    seeds.extend(regressions("config"));
    let tally = smoke("config", hostile::config, &seeds);
    assert!(tally.refused > 0, "no mutation was refused: {tally:?}");
}

#[test]
fn zarr_reader_survives_hostile_files() {
    let template = hostile::zarr_template();
    let mut seeds = template.seeds();
    assert!(seeds.len() >= 10, "{} template files", seeds.len());
    let template_seeds = seeds.len();
    if let Some(fixtures) = fixtures() {
        // Push-T's array metadata and a blosc chunk in place of the template's.
        let pusht = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
        for (theirs, ours) in [
            ("data/state/.zarray", "data/state/.zarray"),
            ("meta/episode_ends/.zarray", "meta/episode_ends/.zarray"),
            ("data/action/0.0", "data/state/0.0"),
        ] {
            if let Ok(bytes) = std::fs::read(pusht.join(theirs)) {
                seeds.extend(template.seed_at(ours, &bytes));
            }
        }
    }
    let reads = (template_seeds, (2, 10));
    folder_smoke(
        "zarr",
        hostile::zarr,
        seeds,
        reads,
        "more than its files can hold",
    );
}
