//! MCAP recorder on its own (non-real-time) thread.
//!
//! Messages are JSON (`message_encoding = "json"`) described by JSON schemas
//! (`schema encoding = "jsonschema"`), which Foxglove opens and plots without plugins.
//!
//! - [`Recorder::create`] opens the file and starts the writer thread;
//!   [`Recorder::add_channel`] registers a topic with its schema and returns a [`ChannelId`].
//! - [`RecorderHandle`] (cloneable, `Send`) submits messages through a bounded queue with
//!   `try_send`: submitting never blocks; when the queue is full the message is dropped and
//!   counted. The control thread itself should not serialise JSON (that allocates): it pushes
//!   plain `Copy` events into a [`crate::handover::ring`], and a non-real-time thread turns them
//!   into recorder messages.
//! - The writer finishes the current MCAP chunk (and flushes it to the OS) at least once per
//!   [`RecorderOptions::flush_interval`] (1 s by default), so a `kill -9` loses at most about
//!   that much. Chunks are assembled in memory and written whole, so a killed recording is a
//!   valid MCAP prefix plus at most one torn chunk; [`read_recording`] reads such a file up to
//!   the damage.
//! - [`Recorder::finish`] (or dropping the recorder) writes the summary section and footer.
//!
//! ```
//! use station_runtime::recorder::{read_summary, json_schema_object, JsonType, Recorder};
//!
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("doc.mcap");
//! let rec = Recorder::create(&path).unwrap();
//! let schema = json_schema_object(&[("t_s", JsonType::Number), ("q", JsonType::NumberArray)]);
//! let ch = rec.add_channel("/slave/state", "SlaveState", &schema).unwrap();
//! let h = rec.handle();
//! h.submit_json(ch, 1_000, &serde_json::json!({"t_s": 0.001, "q": [0.1, 0.2]})).unwrap();
//! rec.finish().unwrap();
//! let s = read_summary(&path).unwrap();
//! assert_eq!(s.channels[0].topic, "/slave/state");
//! assert_eq!(s.channels[0].message_count, 1);
//! assert!(s.finished);
//! ```

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;

/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// Recorder errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecorderError {
    /// The file could not be created, read or written.
    #[error("recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library reported an error.
    #[error("MCAP error: {0}")]
    Mcap(#[from] mcap::McapError),
    /// Invalid options.
    #[error("invalid recorder option `{name}`: {why}")]
    InvalidOption {
        /// Option name.
        name: &'static str,
        /// What is wrong.
        why: &'static str,
    },
    /// A JSON schema or message could not be serialised.
    #[error("JSON serialisation failed: {0}")]
    Json(#[from] serde_json::Error),
    /// The writer thread is gone (finished, or stopped after a write error).
    #[error("the recorder thread has stopped")]
    Closed,
    /// The writer thread could not be started or panicked.
    #[error("recorder thread failed: {0}")]
    Thread(String),
}

/// Why a message was not queued.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SubmitError {
    /// The queue was full; the message was dropped and counted.
    #[error("recorder queue full, message dropped")]
    Full,
    /// The recorder has stopped; the message was dropped and counted.
    #[error("recorder closed, message dropped")]
    Closed,
    /// The message could not be serialised to JSON.
    #[error("message serialisation failed: {0}")]
    Json(#[from] serde_json::Error),
}

/// Identifies a channel of one [`Recorder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(u16);

impl ChannelId {
    /// The MCAP channel id.
    #[must_use]
    pub const fn get(self) -> u16 {
        self.0
    }
}

/// Recorder tuning.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Longest time between two chunk flushes (> 0; default 1 s).
    pub flush_interval: Duration,
    /// Messages the queue holds before submissions are dropped (>= 1; default 65 536).
    pub queue_capacity: usize,
    /// Header `profile` string (default empty).
    pub profile: String,
    /// Compress chunks with zstd (only with the crate's `zstd` feature; ignored otherwise).
    pub zstd: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            flush_interval: Duration::from_secs(1),
            queue_capacity: 65_536,
            profile: String::new(),
            zstd: cfg!(feature = "zstd"),
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    submitted: AtomicU64,
    dropped_full: AtomicU64,
    dropped_closed: AtomicU64,
    written: AtomicU64,
    write_errors: AtomicU64,
    flushes: AtomicU64,
}

/// What the recorder did, returned by [`Recorder::finish`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RecorderReport {
    /// Messages accepted into the queue.
    pub submitted: u64,
    /// Messages written to the file.
    pub written: u64,
    /// Messages dropped because the queue was full.
    pub dropped_full: u64,
    /// Messages dropped because the recorder had stopped.
    pub dropped_closed: u64,
    /// Write failures (the first one stops the recording).
    pub write_errors: u64,
    /// Chunk flushes.
    pub flushes: u64,
}

impl Counters {
    fn report(&self) -> RecorderReport {
        RecorderReport {
            submitted: self.submitted.load(Ordering::Relaxed),
            written: self.written.load(Ordering::Relaxed),
            dropped_full: self.dropped_full.load(Ordering::Relaxed),
            dropped_closed: self.dropped_closed.load(Ordering::Relaxed),
            write_errors: self.write_errors.load(Ordering::Relaxed),
            flushes: self.flushes.load(Ordering::Relaxed),
        }
    }
}

enum Command {
    Message {
        channel: u16,
        log_time_ns: u64,
        data: Vec<u8>,
    },
    AddChannel {
        topic: String,
        schema_name: String,
        schema: Vec<u8>,
        reply: mpsc::Sender<Result<u16, RecorderError>>,
    },
    Flush {
        reply: mpsc::Sender<Result<(), RecorderError>>,
    },
    Finish,
}

/// Owner of a recording: creates channels, hands out [`RecorderHandle`]s, finishes the file.
#[derive(Debug)]
pub struct Recorder {
    tx: SyncSender<Command>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<Result<(), RecorderError>>>,
    path: PathBuf,
}

/// Cloneable, sendable submitter of messages; never blocks.
#[derive(Debug, Clone)]
pub struct RecorderHandle {
    tx: SyncSender<Command>,
    counters: Arc<Counters>,
}

impl Recorder {
    /// Creates (truncates) `path` and starts the writer thread with default options.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, RecorderError> {
        Self::create_with(path, RecorderOptions::default())
    }

    /// Creates (truncates) `path` and starts the writer thread.
    pub fn create_with(
        path: impl AsRef<Path>,
        options: RecorderOptions,
    ) -> Result<Self, RecorderError> {
        let path = path.as_ref().to_path_buf();
        if options.flush_interval.is_zero() {
            return Err(RecorderError::InvalidOption {
                name: "flush_interval",
                why: "must be > 0",
            });
        }
        if options.queue_capacity == 0 {
            return Err(RecorderError::InvalidOption {
                name: "queue_capacity",
                why: "must be >= 1",
            });
        }
        let file = File::create(&path).map_err(|source| RecorderError::Io {
            path: path.clone(),
            source,
        })?;
        let write_options = write_options(&options);
        let writer = write_options.create(BufWriter::new(file))?;
        let (tx, rx) = mpsc::sync_channel(options.queue_capacity);
        let counters = Arc::new(Counters::default());
        let thread_counters = Arc::clone(&counters);
        let flush_interval = options.flush_interval;
        let thread_path = path.clone();
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || {
                writer_thread(writer, rx, &thread_counters, flush_interval, &thread_path)
            })
            .map_err(|e| RecorderError::Thread(e.to_string()))?;
        Ok(Self {
            tx,
            counters,
            thread: Some(thread),
            path,
        })
    }

    /// The file being written.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Registers `topic` with a JSON schema named `schema_name` and returns its id. Waits for
    /// the writer thread (not for the control thread).
    pub fn add_channel(
        &self,
        topic: &str,
        schema_name: &str,
        json_schema: &serde_json::Value,
    ) -> Result<ChannelId, RecorderError> {
        let schema = serde_json::to_vec(json_schema)?;
        let (reply, answer) = mpsc::channel();
        self.tx
            .send(Command::AddChannel {
                topic: topic.to_owned(),
                schema_name: schema_name.to_owned(),
                schema,
                reply,
            })
            .map_err(|_| RecorderError::Closed)?;
        answer
            .recv()
            .map_err(|_| RecorderError::Closed)?
            .map(ChannelId)
    }

    /// A submitter for other threads.
    #[must_use]
    pub fn handle(&self) -> RecorderHandle {
        RecorderHandle {
            tx: self.tx.clone(),
            counters: Arc::clone(&self.counters),
        }
    }

    /// Writes everything queued so far and finishes the current chunk now; waits for it.
    pub fn flush(&self) -> Result<(), RecorderError> {
        let (reply, answer) = mpsc::channel();
        self.tx
            .send(Command::Flush { reply })
            .map_err(|_| RecorderError::Closed)?;
        answer.recv().map_err(|_| RecorderError::Closed)?
    }

    /// Counters so far.
    #[must_use]
    pub fn report(&self) -> RecorderReport {
        self.counters.report()
    }

    /// Writes what is queued, the summary section and the footer, and stops the thread.
    /// Messages submitted after this are dropped and counted as `dropped_closed`.
    pub fn finish(mut self) -> Result<RecorderReport, RecorderError> {
        self.stop()?;
        Ok(self.counters.report())
    }

    fn stop(&mut self) -> Result<(), RecorderError> {
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        // If the thread already stopped (write error) the send fails; join still reports why.
        let _ = self.tx.send(Command::Finish);
        match thread.join() {
            Ok(result) => result,
            Err(_) => Err(RecorderError::Thread("recorder thread panicked".into())),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Err(e) = self.stop() {
            tracing::warn!(path = %self.path.display(), "recording not finished cleanly: {e}");
        }
    }
}

impl RecorderHandle {
    /// Queues `data` (one JSON document) for `channel` at `log_time_ns` (ns since the Unix
    /// epoch is what Foxglove expects; see [`unix_time_ns`]). Never blocks.
    pub fn submit(
        &self,
        channel: ChannelId,
        log_time_ns: u64,
        data: Vec<u8>,
    ) -> Result<(), SubmitError> {
        match self.tx.try_send(Command::Message {
            channel: channel.0,
            log_time_ns,
            data,
        }) {
            Ok(()) => {
                self.counters.submitted.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                self.counters.dropped_full.fetch_add(1, Ordering::Relaxed);
                Err(SubmitError::Full)
            }
            Err(TrySendError::Disconnected(_)) => {
                self.counters.dropped_closed.fetch_add(1, Ordering::Relaxed);
                Err(SubmitError::Closed)
            }
        }
    }

    /// Serialises `value` to JSON and queues it. Never blocks.
    pub fn submit_json<T: Serialize + ?Sized>(
        &self,
        channel: ChannelId,
        log_time_ns: u64,
        value: &T,
    ) -> Result<(), SubmitError> {
        let data = serde_json::to_vec(value)?;
        self.submit(channel, log_time_ns, data)
    }

    /// Messages dropped so far (queue full or recorder closed).
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.counters.dropped_full.load(Ordering::Relaxed)
            + self.counters.dropped_closed.load(Ordering::Relaxed)
    }

    /// Counters so far.
    #[must_use]
    pub fn report(&self) -> RecorderReport {
        self.counters.report()
    }
}

fn write_options(options: &RecorderOptions) -> mcap::WriteOptions {
    let opts = mcap::WriteOptions::new()
        .profile(options.profile.clone())
        // Chunks are built in memory and written whole: a killed process leaves complete chunks
        // plus at most one torn one, never a chunk header with unpatched lengths.
        .disable_seeking(true)
        .use_chunks(true);
    #[cfg(feature = "zstd")]
    let opts = opts.compression(options.zstd.then_some(mcap::Compression::Zstd));
    #[cfg(not(feature = "zstd"))]
    let opts = opts.compression(None);
    opts
}

type McapWriter = mcap::Writer<BufWriter<File>>;

fn writer_thread(
    mut writer: McapWriter,
    rx: Receiver<Command>,
    counters: &Counters,
    flush_interval: Duration,
    path: &Path,
) -> Result<(), RecorderError> {
    let mut sequences: BTreeMap<u16, u32> = BTreeMap::new();
    let mut failed: Option<String> = None;
    let mut dirty = false;
    let mut last_flush = Instant::now();
    loop {
        let wait = flush_interval.saturating_sub(last_flush.elapsed());
        let command = match rx.recv_timeout(wait) {
            Ok(c) => Some(c),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match command {
            Some(Command::Message {
                channel,
                log_time_ns,
                data,
            }) => {
                if failed.is_some() {
                    counters.write_errors.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                let seq = sequences.entry(channel).or_insert(0);
                *seq = seq.wrapping_add(1);
                let header = mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: *seq,
                    log_time: log_time_ns,
                    publish_time: log_time_ns,
                };
                match writer.write_to_known_channel(&header, &data) {
                    Ok(()) => {
                        counters.written.fetch_add(1, Ordering::Relaxed);
                        dirty = true;
                    }
                    Err(e) => {
                        counters.write_errors.fetch_add(1, Ordering::Relaxed);
                        // Unknown channel ids leave the writer usable; I/O errors do not.
                        if !matches!(e, mcap::McapError::UnknownChannel(..)) {
                            tracing::warn!(path = %path.display(), "recording stopped: {e}");
                            failed = Some(e.to_string());
                        }
                    }
                }
            }
            Some(Command::AddChannel {
                topic,
                schema_name,
                schema,
                reply,
            }) => {
                let result = if failed.is_some() {
                    Err(RecorderError::Closed)
                } else {
                    add_channel(&mut writer, &topic, &schema_name, &schema)
                };
                let _ = reply.send(result);
            }
            Some(Command::Flush { reply }) => {
                let result = if failed.is_some() {
                    Err(RecorderError::Closed)
                } else {
                    let r = writer.flush().map_err(RecorderError::from);
                    counters.flushes.fetch_add(1, Ordering::Relaxed);
                    dirty = false;
                    last_flush = Instant::now();
                    r
                };
                if let Err(e) = &result {
                    failed.get_or_insert_with(|| e.to_string());
                }
                let _ = reply.send(result);
            }
            Some(Command::Finish) => break,
            None => {}
        }
        if last_flush.elapsed() >= flush_interval {
            if dirty && failed.is_none() {
                counters.flushes.fetch_add(1, Ordering::Relaxed);
                if let Err(e) = writer.flush() {
                    tracing::warn!(path = %path.display(), "recording stopped: {e}");
                    failed = Some(e.to_string());
                }
            }
            dirty = false;
            last_flush = Instant::now();
        }
    }
    // Writes the summary and footer. After a write failure the writer refuses; report that.
    let finished = writer.finish();
    if let Some(why) = failed {
        return Err(RecorderError::Thread(format!("recording failed: {why}")));
    }
    finished?;
    Ok(())
}

fn add_channel(
    writer: &mut McapWriter,
    topic: &str,
    schema_name: &str,
    schema: &[u8],
) -> Result<u16, RecorderError> {
    let schema_id = writer.add_schema(schema_name, SCHEMA_ENCODING, schema)?;
    let id = writer.add_channel(schema_id, topic, MESSAGE_ENCODING, &BTreeMap::new())?;
    Ok(id)
}

/// Nanoseconds since the Unix epoch (wall clock), the log time Foxglove displays. Not for the
/// control thread's timing (use [`crate::rt::monotonic_ns`] there).
#[must_use]
pub fn unix_time_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// JSON type of a schema property, for [`json_schema_object`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum JsonType {
    /// A number.
    Number,
    /// An integer.
    Integer,
    /// A string.
    String,
    /// A boolean.
    Boolean,
    /// An array of numbers (Foxglove plots `field[0]`, `field[1]`, ...).
    NumberArray,
}

/// A JSON schema for a flat object with the given properties (all required).
#[must_use]
pub fn json_schema_object(properties: &[(&str, JsonType)]) -> serde_json::Value {
    let mut props = serde_json::Map::new();
    for (name, ty) in properties {
        let schema = match ty {
            JsonType::Number => serde_json::json!({"type": "number"}),
            JsonType::Integer => serde_json::json!({"type": "integer"}),
            JsonType::String => serde_json::json!({"type": "string"}),
            JsonType::Boolean => serde_json::json!({"type": "boolean"}),
            JsonType::NumberArray => {
                serde_json::json!({"type": "array", "items": {"type": "number"}})
            }
        };
        props.insert((*name).to_owned(), schema);
    }
    let required: Vec<&str> = properties.iter().map(|(n, _)| *n).collect();
    serde_json::json!({
        "type": "object",
        "properties": props,
        "required": required,
    })
}

// ------------------------------------------------------------------------------------------
// Reading back (tests, tools, integration checks).

/// One channel of a recording as read back.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelSummary {
    /// MCAP channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Schema name (empty when the channel has no schema).
    pub schema_name: String,
    /// Schema encoding (`jsonschema` for this recorder).
    pub schema_encoding: String,
    /// The schema itself.
    pub schema: String,
    /// Message encoding (`json` for this recorder).
    pub message_encoding: String,
    /// Messages read on this channel.
    pub message_count: u64,
    /// Whether log times never decreased on this channel.
    pub log_time_monotonic: bool,
    /// Whether sequence numbers went 1, 2, 3, ... without a gap.
    pub sequence_contiguous: bool,
}

/// Summary of a recording, computed by reading every message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RecordingSummary {
    /// Channels in id order (only those seen before the end or the damage).
    pub channels: Vec<ChannelSummary>,
    /// Messages read.
    pub message_count: u64,
    /// Earliest log time, ns.
    pub start_ns: Option<u64>,
    /// Latest log time, ns.
    pub end_ns: Option<u64>,
    /// Whether the file has a summary section and footer (the writer finished).
    pub finished: bool,
    /// Message count in the file's own statistics record, if it has one.
    pub stats_message_count: Option<u64>,
    /// Why reading stopped before the end (a truncated or damaged file), if it did.
    pub read_error: Option<String>,
}

/// One message read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// MCAP channel id.
    pub channel_id: u16,
    /// Topic.
    pub topic: String,
    /// Per-channel sequence number (from 1).
    pub sequence: u32,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Payload (JSON for this recorder).
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// The payload parsed as JSON.
    pub fn json(&self) -> Result<serde_json::Value, serde_json::Error> {
        serde_json::from_slice(&self.data)
    }
}

/// A recording read back: every readable message in file order, and the summary.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Messages in file order.
    pub messages: Vec<RecordedMessage>,
    /// Summary.
    pub summary: RecordingSummary,
}

impl Recording {
    /// Messages on `topic`, in file order.
    pub fn on_topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a RecordedMessage> {
        self.messages.iter().filter(move |m| m.topic == topic)
    }
}

/// Reads every message of `path` with the mcap crate's linear reader, leniently: a missing end
/// magic is accepted and reading stops at the first damaged record (reported in
/// [`RecordingSummary::read_error`]), keeping everything before it. Loads the file in memory.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording, RecorderError> {
    let path = path.as_ref();
    let buf = std::fs::read(path).map_err(|source| RecorderError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file_summary = mcap::Summary::read(&buf).ok().flatten();
    let stream =
        mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into())?;
    let mut messages = Vec::new();
    let mut channels: BTreeMap<u16, ChannelSummary> = BTreeMap::new();
    let mut last: BTreeMap<u16, (u64, u32)> = BTreeMap::new();
    let mut read_error = None;
    for item in stream {
        let message = match item {
            Ok(m) => m,
            Err(e) => {
                read_error = Some(e.to_string());
                break;
            }
        };
        let ch = &message.channel;
        let entry = channels.entry(ch.id).or_insert_with(|| channel_summary(ch));
        entry.message_count += 1;
        let (prev_time, prev_seq) = last.get(&ch.id).copied().unwrap_or((0, 0));
        if message.log_time < prev_time {
            entry.log_time_monotonic = false;
        }
        if message.sequence != prev_seq.wrapping_add(1) {
            entry.sequence_contiguous = false;
        }
        last.insert(ch.id, (message.log_time, message.sequence));
        messages.push(RecordedMessage {
            channel_id: ch.id,
            topic: ch.topic.clone(),
            sequence: message.sequence,
            log_time_ns: message.log_time,
            data: message.data.into_owned(),
        });
    }
    // Channels known from the file's summary but without messages still count as channels.
    if let Some(summary) = &file_summary {
        for (id, ch) in &summary.channels {
            channels.entry(*id).or_insert_with(|| channel_summary(ch));
        }
    }
    let summary = RecordingSummary {
        channels: channels.into_values().collect(),
        message_count: messages.len() as u64,
        start_ns: messages.iter().map(|m| m.log_time_ns).min(),
        end_ns: messages.iter().map(|m| m.log_time_ns).max(),
        finished: file_summary.is_some(),
        stats_message_count: file_summary
            .as_ref()
            .and_then(|s| s.stats.as_ref())
            .map(|s| s.message_count),
        read_error,
    };
    Ok(Recording { messages, summary })
}

fn channel_summary(ch: &mcap::Channel<'_>) -> ChannelSummary {
    let schema = ch.schema.as_deref();
    ChannelSummary {
        id: ch.id,
        topic: ch.topic.clone(),
        schema_name: schema.map(|s| s.name.clone()).unwrap_or_default(),
        schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
        schema: schema
            .map(|s| String::from_utf8_lossy(&s.data).into_owned())
            .unwrap_or_default(),
        message_encoding: ch.message_encoding.clone(),
        message_count: 0,
        log_time_monotonic: true,
        sequence_contiguous: true,
    }
}

/// [`read_recording`] without keeping the messages.
pub fn read_summary(path: impl AsRef<Path>) -> Result<RecordingSummary, RecorderError> {
    read_recording(path).map(|r| r.summary)
}
