//! One pass over a log file: every message on a mapped topic is decoded (only the fields the plan
//! needs) into time series, camera messages are noted by their place in the read (or, from a ROS
//! bag, kept as payloads), and every topic is counted. [`reread_images`] reads an MCAP file again for
//! the camera messages its frames use.

use std::collections::BTreeMap;
use std::path::Path;

use dpdata_schemas::config::Clock;
use serde::{Deserialize, Serialize};

use super::plan::{FeatureSource, LogPlan};
use super::sync::Series;
use crate::kind::SourceKind;
use crate::message::image::{ImagePayload, ImageReader};
use crate::message::path::FieldPath;
use crate::message::{Codec, Extracted, Extractor};
use crate::source::mcap::{self, IndexedRead, McapChannel, McapScan, RawMessage};
use crate::{Error, Result};

/// Distinct skip reasons kept per topic; later ones are counted under "other".
const MAX_REASONS: usize = 8;

/// What happened to the messages of one topic.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct TopicCounts {
    /// The topic.
    pub topic: String,
    /// Its message type.
    pub schema: Option<String>,
    /// Messages read.
    pub messages: u64,
    /// Messages decoded into a feature.
    pub decoded: u64,
    /// Messages skipped, by reason.
    pub skipped: BTreeMap<String, u64>,
    /// Whether a feature reads this topic.
    pub mapped: bool,
}

impl TopicCounts {
    fn skip(&mut self, reason: String) {
        let key = if self.skipped.len() < MAX_REASONS || self.skipped.contains_key(&reason) {
            reason
        } else {
            "other".into()
        };
        *self.skipped.entry(key).or_default() += 1;
    }

    /// Adds the counts of another channel of the same topic.
    fn absorb(&mut self, other: TopicCounts) {
        self.messages += other.messages;
        self.decoded += other.decoded;
        for (reason, n) in other.skipped {
            *self.skipped.entry(reason).or_default() += n;
        }
    }
}

/// Where a camera message's payload is until its frame is encoded.
#[derive(Debug, Clone, PartialEq)]
pub enum PayloadAt {
    /// Held since the read (a ROS bag's, which is read once).
    Held(ImagePayload),
    /// The `n`th camera message of the read, which [`reread_images`] finds again.
    Message(u64),
}

/// Camera payloads of one topic in time order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImageSeries {
    /// Times, ns, ascending.
    pub times: Vec<i64>,
    /// Payloads, one per time.
    pub payloads: Vec<PayloadAt>,
}

/// How an MCAP file was read, so that [`reread_images`] reads it again the same way and meets its
/// camera messages in the same order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reader {
    /// Through the chunk indexes, in log-time order.
    Indexed,
    /// Record by record, in file order.
    Linear,
}

/// Everything one file gave.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Collected {
    /// Vector series by slot.
    pub vectors: Vec<Series>,
    /// Image series by slot.
    pub images: Vec<ImageSeries>,
    /// Times of the marker topic's messages.
    pub markers: Vec<i64>,
    /// Times of every decoded message on a mapped topic, ascending (for gap splitting).
    pub activity: Vec<i64>,
    /// Per topic, by name.
    pub topics: BTreeMap<String, TopicCounts>,
    /// Why reading stopped early, for a truncated or damaged file.
    pub truncated: Option<String>,
    /// How the file was read: `chunk indexes`, `linear (why the indexes were not used)`, `rosbags`.
    pub reader: String,
    /// Things the reader warns about (declared and yielded counts that differ).
    pub warnings: Vec<String>,
    /// How to read the file's camera messages again (`None`: their payloads are held).
    pub reread: Option<Reader>,
}

/// What one channel feeds.
struct Feed {
    /// Vector sources on this topic: (slot, first path, path count, dims).
    vectors: Vec<(usize, usize, usize)>,
    extractor: Option<Extractor>,
    images: Vec<(usize, ImageReader)>,
    /// Reads `header.stamp` when the clock asks for it.
    stamp: Option<Extractor>,
    marker: bool,
}

fn time_of(message: &RawMessage<'_>, clock: Clock, stamp: Option<&Extractor>) -> i64 {
    let fallback = match clock {
        Clock::PublishTime => message.publish_time_ns,
        _ => message.log_time_ns,
    } as i64;
    // A stamp past what i64 nanoseconds hold (only a hostile schema's float seconds can be) is not used.
    let stamped = match stamp.map(|s| s.extract(message.data)) {
        Some(Ok(e)) if e.values.len() == 2 => (e.values[0] as i64)
            .checked_mul(1_000_000_000)
            .and_then(|ns| ns.checked_add(e.values[1] as i64)),
        _ => None,
    };
    stamped.unwrap_or(fallback)
}

fn build_feed(
    plan: &LogPlan,
    channel: &McapChannel,
    clock: Clock,
    marker_topic: Option<&str>,
) -> std::result::Result<Option<Feed>, String> {
    let marker = marker_topic == Some(channel.topic.as_str());
    let mut paths: Vec<FieldPath> = Vec::new();
    let mut vectors = Vec::new();
    let mut image_slots = Vec::new();
    for feature in &plan.features {
        match &feature.source {
            FeatureSource::Vector(sources) => {
                for source in sources.iter().filter(|s| s.topic == channel.topic) {
                    vectors.push((source.slot, paths.len(), source.fields.len()));
                    paths.extend(source.fields.iter().cloned());
                }
            }
            FeatureSource::Image { topic, slot, .. } if *topic == channel.topic => {
                image_slots.push(*slot)
            }
            _ => {}
        }
    }
    if vectors.is_empty() && image_slots.is_empty() && !marker {
        return Ok(None);
    }
    let codec = channel.codec();
    if vectors.is_empty() && image_slots.is_empty() {
        // A marker topic only needs its times.
        return Ok(Some(Feed {
            vectors,
            extractor: None,
            images: Vec::new(),
            stamp: None,
            marker,
        }));
    }
    let codec = codec.map_err(|e| e.to_string())?;
    let stamp = match (clock, &codec) {
        (Clock::HeaderStamp, Codec::Ros { registry, .. })
            if registry.root_def().field_index("header").is_some() =>
        {
            let path = FieldPath::parse("header.stamp").map_err(|e| e.to_string())?;
            Extractor::new(codec.clone(), vec![path]).ok()
        }
        _ => None,
    };
    let extractor = if vectors.is_empty() {
        None
    } else {
        Some(
            Extractor::new(codec.clone(), paths)
                .map_err(|e| format!("topic {}: {e}", channel.topic))?,
        )
    };
    let images = image_slots
        .into_iter()
        .map(|slot| ImageReader::new(&codec).map(|r| (slot, r)))
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| format!("topic {}: {e}", channel.topic))?;
    Ok(Some(Feed {
        vectors,
        extractor,
        images,
        stamp,
        marker,
    }))
}

/// A series under construction: samples in file order.
#[derive(Default)]
struct Pending {
    times: Vec<i64>,
    values: Vec<f64>,
    width: Option<usize>,
    quaternions: Vec<usize>,
}

/// The state of one pass over a file.
struct Collector<'a> {
    plan: &'a LogPlan,
    clock: Clock,
    marker_topic: Option<&'a str>,
    mapped: Vec<&'a str>,
    /// Which file of a multi-file read is being read: channel ids are per file.
    stream: u32,
    feeds: BTreeMap<(u32, u16), std::result::Result<Option<Feed>, String>>,
    channel_counts: BTreeMap<(u32, u16), TopicCounts>,
    scratch: Extracted,
    pending: Vec<Pending>,
    images: Vec<Vec<(i64, PayloadAt)>>,
    /// Whether payloads are held (a read that cannot be repeated) or noted by their place.
    hold_images: bool,
    /// Camera messages met so far: the place of the next one.
    camera_messages: u64,
    collected: Collected,
}

impl<'a> Collector<'a> {
    fn new(
        plan: &'a LogPlan,
        clock: Clock,
        marker_topic: Option<&'a str>,
        hold_images: bool,
    ) -> Collector<'a> {
        Collector {
            plan,
            clock,
            marker_topic,
            mapped: plan.topics(),
            stream: 0,
            feeds: BTreeMap::new(),
            channel_counts: BTreeMap::new(),
            scratch: Extracted::default(),
            pending: (0..plan.vector_slots).map(|_| Pending::default()).collect(),
            images: vec![Vec::new(); plan.image_slots],
            hold_images,
            camera_messages: 0,
            collected: Collected::default(),
        }
    }

    fn counts(&mut self, channel: &McapChannel) -> &mut TopicCounts {
        let mapped = &self.mapped;
        self.channel_counts
            .entry((self.stream, channel.id))
            .or_insert_with(|| TopicCounts {
                topic: channel.topic.clone(),
                schema: channel.schema.as_ref().map(|s| s.name.clone()),
                mapped: mapped.contains(&channel.topic.as_str()),
                ..TopicCounts::default()
            })
    }

    fn on_message(&mut self, channel: &McapChannel, message: RawMessage<'_>) {
        self.counts(channel).messages += 1;
        let (plan, clock, marker_topic) = (self.plan, self.clock, self.marker_topic);
        let feed = self
            .feeds
            .entry((self.stream, channel.id))
            .or_insert_with(|| build_feed(plan, channel, clock, marker_topic));
        let counts = self
            .channel_counts
            .get_mut(&(self.stream, channel.id))
            .expect("counted above");
        let feed = match feed {
            Ok(Some(feed)) => feed,
            Ok(None) => return,
            Err(reason) => return counts.skip(reason.clone()),
        };
        let time = time_of(&message, clock, feed.stamp.as_ref());
        // Counted before anything can skip the message, as `reread_images` counts.
        let place = self.camera_messages;
        if !feed.images.is_empty() {
            self.camera_messages += 1;
        }
        if feed.marker {
            self.collected.markers.push(time);
        }
        if let Some(extractor) = &feed.extractor {
            let extracted = &mut self.scratch;
            if let Err(reason) = extractor.extract_into(message.data, extracted) {
                return counts.skip(reason.to_string());
            }
            let range = |first: usize, count: usize| {
                let start = extracted.starts[first];
                let end = extracted
                    .starts
                    .get(first + count)
                    .copied()
                    .unwrap_or(extracted.values.len());
                start..end
            };
            // Check every source's width before any is appended, so a message counts once.
            for &(slot, first, count) in &feed.vectors {
                let width = range(first, count).len();
                match self.pending[slot].width {
                    Some(expected) if expected != width => {
                        return counts.skip(format!(
                            "{width} values where earlier messages had {expected}"
                        ));
                    }
                    _ => {}
                }
            }
            for &(slot, first, count) in &feed.vectors {
                let rows = range(first, count);
                let series = &mut self.pending[slot];
                if series.width.is_none() {
                    series.width = Some(rows.len());
                    series.quaternions = extracted
                        .quaternions
                        .iter()
                        .filter(|&&q| q >= rows.start && q + 4 <= rows.end)
                        .map(|q| q - rows.start)
                        .collect();
                }
                series.times.push(time);
                series.values.extend_from_slice(&extracted.values[rows]);
            }
        }
        for (slot, reader) in &feed.images {
            match reader.payload(message.data) {
                Ok(payload) => self.images[*slot].push((
                    time,
                    if self.hold_images {
                        PayloadAt::Held(payload)
                    } else {
                        PayloadAt::Message(place)
                    },
                )),
                Err(reason) => return counts.skip(reason.to_string()),
            }
        }
        if !feed.vectors.is_empty() || !feed.images.is_empty() {
            counts.decoded += 1;
            self.collected.activity.push(time);
        }
    }

    fn finish(mut self, scan: McapScan, reader: String, reread: Option<Reader>) -> Collected {
        // Through the indexes, the channels nobody asked for are counted from the statistics.
        for (id, declared) in scan.declared_counts.iter().flatten() {
            if let Some(channel) = scan.channels.get(id) {
                let counts = self.counts(channel);
                if !counts.mapped {
                    counts.messages += declared;
                }
            }
        }
        let mut collected = self.collected;
        // A topic may have several channels (one per schema version or publisher).
        for counts in self.channel_counts.into_values() {
            match collected.topics.get_mut(&counts.topic) {
                Some(topic) => topic.absorb(counts),
                None => {
                    collected.topics.insert(counts.topic.clone(), counts);
                }
            }
        }
        collected.reader = reader;
        collected.reread = reread;
        collected.truncated = scan.truncated;
        collected.vectors = self.pending.into_iter().map(into_series).collect();
        collected.images = self
            .images
            .into_iter()
            .map(|mut samples| {
                // Stable: equal times keep the order of the read.
                samples.sort_by_key(|(t, _)| *t);
                let (times, payloads) = samples.into_iter().unzip();
                ImageSeries { times, payloads }
            })
            .collect();
        collected.markers.sort_unstable();
        collected.activity.sort_unstable();
        collected
    }
}

/// Reads `path` once and collects what `plan` maps. MCAP goes through the chunk indexes when the
/// summary is complete (only the chunks holding mapped topics, in log-time order), else as a linear
/// stream; ROS bags go through rosbags.
pub fn collect(
    path: &Path,
    kind: SourceKind,
    plan: &LogPlan,
    clock: Clock,
    marker_topic: Option<&str>,
) -> Result<Collected> {
    let as_input = |e: Error| match e {
        Error::Input { .. } => e,
        other => Error::input(path, other.to_string()),
    };
    if kind != SourceKind::Mcap {
        return collect_bag(path, plan, clock, marker_topic);
    }
    let topics = read_topics(plan, marker_topic);
    let mut collector = Collector::new(plan, clock, marker_topic, false);
    let indexed = mcap::read_indexed(path, &topics, |channel, message| {
        collector.on_message(channel, message);
        Ok(())
    })
    .map_err(as_input)?;
    let why = match indexed {
        IndexedRead::Read(scan) => {
            return Ok(collector.finish(scan, "chunk indexes".into(), Some(Reader::Indexed)))
        }
        IndexedRead::Unusable(why) => why,
    };
    let mut collector = Collector::new(plan, clock, marker_topic, false);
    let scan = mcap::read(path, |channel, message| {
        collector.on_message(channel, message);
        Ok(())
    })
    .map_err(as_input)?;
    Ok(collector.finish(scan, format!("linear ({why})"), Some(Reader::Linear)))
}

/// The topics a read of `plan` asks for (a re-read asks for the same, so its order is the same).
fn read_topics<'a>(plan: &'a LogPlan, marker_topic: Option<&'a str>) -> Vec<&'a str> {
    let mut topics = plan.topics();
    topics.extend(marker_topic);
    topics
}

/// Reads the MCAP file at `path` again as `reader` read it first, and hands `on_payload` the payload
/// of each camera message `wanted` names (by its place in the read, with the time the first read
/// gave it; ascending places), with the index into `wanted`. A file that changed since, so that a
/// wanted message is missing or has another time, is an error.
pub fn reread_images(
    path: &Path,
    plan: &LogPlan,
    (clock, marker_topic): (Clock, Option<&str>),
    reader: Reader,
    wanted: &[(u64, i64)],
    mut on_payload: impl FnMut(usize, ImagePayload) -> Result<()>,
) -> Result<()> {
    let changed = |what: String| {
        Error::input(
            path,
            format!("the file changed while it was being ingested: {what}"),
        )
    };
    let topics = read_topics(plan, marker_topic);
    let mut feeds = BTreeMap::new();
    let (mut place, mut next) = (0u64, 0usize);
    let on_message = |channel: &McapChannel, message: RawMessage<'_>| -> Result<()> {
        let feed = feeds
            .entry(channel.id)
            .or_insert_with(|| build_feed(plan, channel, clock, marker_topic));
        let Ok(Some(feed)) = feed else {
            return Ok(());
        };
        let Some((_, images)) = feed.images.first() else {
            return Ok(());
        };
        let here = place;
        place += 1;
        let Some(&(at, time)) = wanted.get(next).filter(|(at, _)| *at == here) else {
            return Ok(());
        };
        let read_time = time_of(&message, clock, feed.stamp.as_ref());
        if read_time != time {
            return Err(changed(format!(
                "camera message {at} on {} is at {read_time} ns, it was at {time} ns",
                channel.topic
            )));
        }
        let payload = images
            .payload(message.data)
            .map_err(|e| changed(format!("camera message {at} on {}: {e}", channel.topic)))?;
        on_payload(next, payload)?;
        next += 1;
        Ok(())
    };
    match reader {
        Reader::Indexed => {
            if let IndexedRead::Unusable(why) = mcap::read_indexed(path, &topics, on_message)? {
                return Err(changed(format!(
                    "its chunk indexes are no longer usable ({why})"
                )));
            }
        }
        Reader::Linear => {
            mcap::read(path, on_message)?;
        }
    }
    match wanted.get(next) {
        Some((at, _)) => Err(changed(format!(
            "camera message {at} is gone ({place} camera messages read)"
        ))),
        None => Ok(()),
    }
}

#[cfg(feature = "rosbags")]
fn collect_bag(
    path: &Path,
    plan: &LogPlan,
    clock: Clock,
    marker_topic: Option<&str>,
) -> Result<Collected> {
    // The bridge decodes with the GIL released, so the collector travels behind a lock.
    let collector = std::sync::Mutex::new(Collector::new(plan, clock, marker_topic, true));
    let read = crate::bags::read_with_fallback(
        path,
        &mut |channel, message| {
            if let Ok(mut c) = collector.lock() {
                c.on_message(channel, message);
            }
        },
        &mut || {
            if let Ok(mut c) = collector.lock() {
                c.stream += 1;
            }
        },
    )?;
    let collector = collector
        .into_inner()
        .map_err(|_| Error::input(path, "a decoding thread failed"))?;
    let scan = McapScan {
        channels: read.channels,
        ..McapScan::default()
    };
    let mut collected = collector.finish(scan, read.reader, None);
    collected.warnings = read.warnings;
    Ok(collected)
}

#[cfg(not(feature = "rosbags"))]
fn collect_bag(path: &Path, _: &LogPlan, _: Clock, _: Option<&str>) -> Result<Collected> {
    Err(Error::input(
        path,
        "this dpdata was built without the `rosbags` feature, so ROS bags cannot be read (MCAP can)",
    ))
}

/// Sorts a series into time order (stable: equal times keep file order).
fn into_series(p: Pending) -> Series {
    let width = p.width.unwrap_or(0);
    let mut order: Vec<usize> = (0..p.times.len()).collect();
    order.sort_by_key(|&i| p.times[i]);
    let mut values = Vec::with_capacity(p.values.len());
    for &i in &order {
        values.extend_from_slice(&p.values[i * width..(i + 1) * width]);
    }
    Series {
        times: order.iter().map(|&i| p.times[i]).collect(),
        values,
        width,
        quaternions: p.quaternions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_schemas::config::Config;
    use dpdata_tasks::sample_task::SampleTask;

    /// The sample task's config, whose logs the test writes.
    const CONFIG: &str = include_str!("../../../presets/sample.toml");

    #[test]
    fn a_reread_meets_the_camera_messages_again_and_names_a_file_that_changed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let task = SampleTask::default();
        let demos = task.demos(2, 7);
        let (path, other) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        crate::sample_logs::write_demo(&path, &task, &demos[0], 0, 7).expect("log a");
        crate::sample_logs::write_demo(&other, &task, &demos[1], 1, 7).expect("log b");
        let config = Config::parse(CONFIG).expect("config");
        let plan = LogPlan::new(&config, &path).expect("plan");
        let collected =
            collect(&path, SourceKind::Mcap, &plan, Clock::LogTime, None).expect("read");
        assert_eq!(collected.reread, Some(Reader::Indexed));
        let series = &collected.images[0];
        let wanted: Vec<(u64, i64)> = series
            .payloads
            .iter()
            .zip(&series.times)
            .map(|(at, time)| match at {
                PayloadAt::Message(place) => (*place, *time),
                PayloadAt::Held(_) => panic!("an MCAP read holds no payload"),
            })
            .collect();
        assert!(wanted.len() > 20, "{} camera messages", wanted.len());
        // What a read that holds the payloads gives, through the same reader.
        let mut holding = Collector::new(&plan, Clock::LogTime, None, true);
        mcap::read_indexed(&path, &read_topics(&plan, None), |c, m| {
            holding.on_message(c, m);
            Ok(())
        })
        .expect("held read");
        let held: Vec<(i64, PayloadAt)> = std::mem::take(&mut holding.images[0]);
        let mut sorted = wanted.clone();
        sorted.sort_unstable();
        let mut again = Vec::new();
        let how = (Clock::LogTime, None);
        reread_images(
            &path,
            &plan,
            how,
            Reader::Indexed,
            &sorted,
            |at, payload| {
                again.push((at, payload));
                Ok(())
            },
        )
        .expect("reread");
        assert_eq!(again.len(), sorted.len());
        for (k, (at, payload)) in again.iter().enumerate() {
            assert_eq!(*at, k);
            let (time, PayloadAt::Held(first)) = &held[sorted[k].0 as usize] else {
                panic!("held");
            };
            assert_eq!((*time, first), (sorted[k].1, payload), "camera message {k}");
        }
        // Every other frame only: the same payloads, and their indexes in the shorter list.
        let every_other: Vec<(u64, i64)> = sorted.iter().copied().step_by(2).collect();
        let mut fewer = Vec::new();
        reread_images(&path, &plan, how, Reader::Indexed, &every_other, |at, p| {
            fewer.push((at, p));
            Ok(())
        })
        .expect("a reread of fewer");
        assert_eq!(fewer.len(), every_other.len());
        assert_eq!(fewer[1], (1, again[2].1.clone()));
        // The file replaced by another recording between the reads.
        std::fs::copy(&other, &path).expect("replace");
        let error = reread_images(&path, &plan, how, Reader::Indexed, &sorted, |_, _| Ok(()))
            .expect_err("a changed file");
        let text = error.to_string();
        assert!(text.contains("a.mcap"), "{text}");
        assert!(
            text.contains("changed while it was being ingested"),
            "{text}"
        );
    }
}
