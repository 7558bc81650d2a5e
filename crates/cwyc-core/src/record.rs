//! Run logs as MCAP files with JSON-schema channels (readable by Foxglove and by Python's `mcap`).
//!
//! A [`McapLog`] owns one `.mcap` file. Every topic is a channel whose messages are JSON
//! (message encoding `json`) described by a JSON schema (schema encoding `jsonschema`) that is
//! generated from the Rust type with `schemars`, so a reader knows every field without this
//! code. Log times are chosen by the caller; the training loop uses simulated time (env steps ×
//! dt), so two seeded runs produce identical message streams.
//!
//! # Crash safety
//! Messages go into chunks; [`McapLog::flush`] closes the current chunk and flushes the file.
//! A process killed before [`McapLog::finish`] leaves a file without summary and footer whose
//! flushed chunks are intact: [`read_messages`] (and Python's
//! `mcap.reader.NonSeekingReader(..., log_time_order=False)`) recover every message up to the
//! last flush. [`McapLog`] flushes by itself every `flush_every` messages.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::Serialize;

/// Errors of the run log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// Creating or writing the file failed.
    #[error("log {path}: {source}")]
    Io {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer or reader failed.
    #[error("log {path}: {source}")]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// A message could not be serialised.
    #[error("log {path}: topic {topic}: {source}")]
    Json {
        /// The log file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The serde error.
        source: serde_json::Error,
    },
    /// The file is damaged: a chunk whose CRC does not match, a record that does not parse
    /// before the end of a complete file, or a message that is not JSON.
    #[error("log {path}: corrupt at message #{message}{}: {reason}", topic.as_ref().map_or(String::new(), |t| format!(" (topic {t})")))]
    Corrupt {
        /// The log file.
        path: PathBuf,
        /// How many messages were read before the damage (the damaged one's index).
        message: u64,
        /// The damaged message's topic, when it is known.
        topic: Option<String>,
        /// What is wrong.
        reason: String,
    },
    /// A topic was written before it was declared with [`McapLog::channel`].
    #[error("log {path}: unknown channel {channel}")]
    UnknownChannel {
        /// The log file.
        path: PathBuf,
        /// The channel id.
        channel: u16,
    },
}

/// A channel of a [`McapLog`], returned by [`McapLog::channel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Channel(u16);

/// A run log: one MCAP file with JSON-schema channels.
pub struct McapLog {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    topics: BTreeMap<u16, String>,
    sequence: u32,
    since_flush: usize,
    flush_every: usize,
}

impl McapLog {
    /// Creates (truncating) the log at `path`. `flush_every` messages close a chunk and flush
    /// the file (at least 1).
    ///
    /// # Errors
    /// [`RecordError::Io`] or [`RecordError::Mcap`] if the file cannot be created.
    pub fn create(path: &Path, flush_every: usize) -> Result<Self, RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("cwyc ", env!("CARGO_PKG_VERSION")));
        let writer = mcap::Writer::with_options(BufWriter::new(file), opts).map_err(|source| {
            RecordError::Mcap {
                path: path.to_path_buf(),
                source,
            }
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            topics: BTreeMap::new(),
            sequence: 0,
            since_flush: 0,
            flush_every: flush_every.max(1),
        })
    }

    /// The file this log writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn writer(&mut self) -> &mut mcap::Writer<BufWriter<File>> {
        self.writer
            .as_mut()
            .expect("invariant: the writer exists until finish() consumes the log")
    }

    /// Declares topic `topic` carrying messages of type `T`, with `schema_name` (e.g.
    /// `cwyc.Competence`, or `foxglove.SceneUpdate` for a channel Foxglove's 3D panel draws).
    ///
    /// # Errors
    /// [`RecordError::Mcap`] if the schema or channel record cannot be written.
    pub fn channel<T: JsonSchema>(
        &mut self,
        topic: &str,
        schema_name: &str,
    ) -> Result<Channel, RecordError> {
        let schema =
            serde_json::to_vec(&schemars::schema_for!(T)).map_err(|source| RecordError::Json {
                path: self.path.clone(),
                topic: topic.into(),
                source,
            })?;
        let sid = self
            .writer()
            .add_schema(schema_name, "jsonschema", &schema)
            .map_err(|e| self.mcap_err(e))?;
        let cid = self
            .writer()
            .add_channel(sid, topic, "json", &BTreeMap::new())
            .map_err(|e| self.mcap_err(e))?;
        self.topics.insert(cid, topic.to_string());
        Ok(Channel(cid))
    }

    /// Writes one message at `log_time_ns`.
    ///
    /// # Errors
    /// [`RecordError::UnknownChannel`], [`RecordError::Json`] or [`RecordError::Mcap`].
    pub fn write<T: Serialize>(
        &mut self,
        channel: Channel,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), RecordError> {
        let Some(topic) = self.topics.get(&channel.0) else {
            return Err(RecordError::UnknownChannel {
                path: self.path.clone(),
                channel: channel.0,
            });
        };
        let data = serde_json::to_vec(msg).map_err(|source| RecordError::Json {
            path: self.path.clone(),
            topic: topic.clone(),
            source,
        })?;
        self.write_raw(channel, log_time_ns, &data)
    }

    /// Writes one message whose payload is already serialised JSON (e.g. copied from another
    /// log by [`for_each_raw`]).
    ///
    /// # Errors
    /// [`RecordError::UnknownChannel`] or [`RecordError::Mcap`].
    pub fn write_raw(
        &mut self,
        channel: Channel,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        if !self.topics.contains_key(&channel.0) {
            return Err(RecordError::UnknownChannel {
                path: self.path.clone(),
                channel: channel.0,
            });
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer()
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_err(e))?;
        self.since_flush += 1;
        if self.since_flush >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and flushes it to the file: everything written so far survives
    /// a crash.
    ///
    /// # Errors
    /// [`RecordError::Mcap`] if writing fails.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.since_flush = 0;
        self.writer().flush().map_err(|e| self.mcap_err(e))
    }

    /// Writes the summary and footer and closes the file.
    ///
    /// # Errors
    /// [`RecordError::Mcap`] if writing fails.
    pub fn finish(mut self) -> Result<(), RecordError> {
        let mut w = self.writer.take().expect("invariant: finish() runs once");
        w.finish().map_err(|e| self.mcap_err(e))?;
        Ok(())
    }
}

impl Drop for McapLog {
    fn drop(&mut self) {
        // Dropped without finish() (an error path): close the file properly anyway. The mcap
        // writer's own Drop would do the same but panics on an I/O error.
        if let Some(mut w) = self.writer.take() {
            let _ = w.finish();
        }
    }
}

/// One message read back from a log.
#[derive(Clone, Debug, PartialEq)]
pub struct LoggedMessage {
    /// The channel's topic.
    pub topic: String,
    /// The schema's name.
    pub schema: String,
    /// Log time in ns.
    pub log_time: u64,
    /// The decoded JSON message.
    pub json: serde_json::Value,
}

/// Calls `f(topic, schema name, log_time, data)` for the messages of a log in file order, with
/// the raw (JSON) payload, until `f` returns `false`; a log whose writer was killed is read up
/// to its last flush. Returns whether the whole file was read (`false` for a killed writer's
/// log or an early stop). For copying logs without parsing every message.
///
/// Chunk CRCs are checked. A file that ends in the middle of a record without the closing
/// magic is a killed writer's log (its flushed chunks are read); any other damage is an
/// error, so corruption is never read as data.
///
/// # Errors
/// [`RecordError::Io`] if the file cannot be read, [`RecordError::Mcap`] if it is not an MCAP
/// file, [`RecordError::Corrupt`] for damage.
pub fn for_each_raw(
    path: &Path,
    mut f: impl FnMut(&str, &str, u64, &[u8]) -> bool,
) -> Result<bool, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::Mcap {
            path: path.to_path_buf(),
            source: mcap::McapError::BadMagic,
        });
    }
    // A finished log ends with the magic; only an unfinished one may end mid-record.
    let finished = bytes.len() >= 2 * mcap::MAGIC.len() && bytes.ends_with(mcap::MAGIC);
    let corrupt = |message, reason| corrupt(path, message, reason);
    if finished {
        check_data_section_crc(&bytes).map_err(|reason| corrupt(0, reason))?;
        return read_stream(path, &bytes, true, &mut f);
    }
    // An unfinished log: only its last record may be cut off (a killed writer's tail). Every
    // record before it is read whole, so running out of bytes inside one of those is damage.
    match find_tail(&bytes) {
        Ok(tail) => read_stream(path, &bytes[..tail], false, &mut f),
        Err(Damage { at, reason }) => {
            // How many messages come before the damage (for the error only; none is returned).
            let mut before = 0u64;
            let _ = read_stream(path, &bytes[..at], false, &mut |_, _, _, _| {
                before += 1;
                true
            });
            Err(corrupt(
                before,
                format!("{reason} (damage, not a killed writer's cut-off tail)"),
            ))
        }
    }
}

/// Damage found by [`find_tail`]: the record at byte `at` and what is wrong with it.
struct Damage {
    at: usize,
    reason: String,
}

/// MCAP record opcodes ([`find_tail`] checks the fields of these when they are cut off).
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const DATA_END: u8 = 0x0F;
}

/// Where the cut-off tail of an unfinished log starts: the offset of the record that runs
/// past the end of the file, or the file's length when it ends between records. Walks the
/// top-level records (opcode, length) from the start. A record of an unknown opcode, or a
/// cut-off record whose own fields (as far as they are in the file) disagree with its length,
/// is damage: a killed writer's last record is one it was writing whole (or the placeholder
/// of the chunk it had begun, length `u64::MAX`), never one with a wrong length.
fn find_tail(bytes: &[u8]) -> std::result::Result<usize, Damage> {
    let mut at = mcap::MAGIC.len();
    let mut previous = None;
    while at < bytes.len() {
        let opcode = bytes[at];
        if previous == Some(op::FOOTER) && mcap::MAGIC.starts_with(&bytes[at..]) {
            return Ok(at); // cut inside the closing magic
        }
        previous = Some(opcode);
        if !(op::HEADER..=op::DATA_END).contains(&opcode) {
            return Err(Damage {
                at,
                reason: format!("a record of unknown opcode {opcode:#04x} at byte {at}"),
            });
        }
        if at == mcap::MAGIC.len() && opcode != op::HEADER {
            return Err(Damage {
                at,
                reason: format!(
                    "the first record (byte {at}) is not a header (opcode {opcode:#04x})"
                ),
            });
        }
        let Some(len) = bytes.get(at + 1..at + 9) else {
            return Ok(at); // cut inside the record's opcode and length
        };
        let len = u64::from_le_bytes(len.try_into().expect("invariant: 8 bytes"));
        let body = at + 9;
        match u64::try_from(bytes.len() - body)
            .ok()
            .filter(|&present| len <= present)
        {
            Some(_) => {
                at = body + usize::try_from(len).expect("invariant: within the file");
            }
            None => {
                return cut_record_fits(opcode, len, &bytes[body..])
                    .map(|()| at)
                    .map_err(|reason| Damage {
                        at,
                        reason: format!("the record at byte {at} (opcode {opcode:#04x}) {reason}"),
                    });
            }
        }
    }
    Ok(at)
}

/// Whether a record of `opcode` whose length field says `len` but of which only `body` is in
/// the file can be a cut-off record: its fields, as far as they are present, must add up to
/// `len` (a chunk still being written has the placeholder length `u64::MAX` and placeholder
/// sizes and CRC). Records whose fields do not determine their length pass.
fn cut_record_fits(opcode: u8, len: u64, body: &[u8]) -> std::result::Result<(), String> {
    let mut f = Fields { body, pos: 0 };
    let implied = match opcode {
        op::HEADER => f.prefixed().and_then(|()| f.prefixed()).map(|()| f.pos),
        op::SCHEMA => f
            .skip(2)
            .and_then(|()| f.prefixed())
            .and_then(|()| f.prefixed())
            .and_then(|()| f.prefixed())
            .map(|()| f.pos),
        op::CHANNEL => f
            .skip(4)
            .and_then(|()| f.prefixed())
            .and_then(|()| f.prefixed())
            .and_then(|()| f.prefixed())
            .map(|()| f.pos),
        op::MESSAGE_INDEX => f.skip(2).and_then(|()| f.prefixed()).map(|()| f.pos),
        op::CHUNK => {
            const PLACEHOLDER: u64 = u64::MAX;
            let fixed = f.skip(16).and_then(|()| f.u64()).zip(f.u32());
            let compressed = f.prefixed().and_then(|()| f.u64());
            if len == PLACEHOLDER {
                // A chunk begun but not finished: its sizes and CRC are placeholders too.
                let placeholder = fixed
                    .is_none_or(|(size, crc)| size == PLACEHOLDER && crc == u32::MAX)
                    && compressed.is_none_or(|c| c == PLACEHOLDER);
                return if placeholder {
                    Ok(())
                } else {
                    Err("is an unfinished chunk whose sizes are not placeholders".into())
                };
            }
            compressed.map(|c| f.pos.saturating_add(c))
        }
        _ => None,
    };
    match implied {
        Some(n) if n != len => Err(format!(
            "runs past the end of the file: its length says {len} bytes, its fields {n}"
        )),
        _ => Ok(()),
    }
}

/// A reader of a record's fields that knows their offsets even where the bytes are missing.
struct Fields<'a> {
    body: &'a [u8],
    /// The offset of the next field in the record's body.
    pos: u64,
}

impl Fields<'_> {
    fn bytes<const N: usize>(&mut self) -> Option<[u8; N]> {
        let at = usize::try_from(self.pos).ok()?;
        let b = self.body.get(at..at.checked_add(N)?)?.try_into().ok()?;
        self.pos += N as u64;
        Some(b)
    }

    fn u32(&mut self) -> Option<u32> {
        self.bytes::<4>().map(u32::from_le_bytes)
    }

    fn u64(&mut self) -> Option<u64> {
        self.bytes::<8>().map(u64::from_le_bytes)
    }

    fn skip(&mut self, n: u64) -> Option<()> {
        self.pos = self.pos.checked_add(n)?;
        Some(())
    }

    /// A string, byte array or map: a `u32` length, then that many bytes (not needed here).
    fn prefixed(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(u64::from(n))
    }
}

/// A [`RecordError::Corrupt`] whose topic is not known.
fn corrupt(path: &Path, message: u64, reason: String) -> RecordError {
    RecordError::Corrupt {
        path: path.to_path_buf(),
        message,
        topic: None,
        reason,
    }
}

fn read_stream(
    path: &Path,
    bytes: &[u8],
    finished: bool,
    f: &mut impl FnMut(&str, &str, u64, &[u8]) -> bool,
) -> Result<bool, RecordError> {
    let corrupt = |message, reason| corrupt(path, message, reason);
    use mcap::read::Options;
    let options = if finished {
        Options::ValidateChunkCrcs.into()
    } else {
        Options::ValidateChunkCrcs | Options::IgnoreEndMagic
    };
    let mut stream = mcap::MessageStream::new_with_options(bytes, options)
        .map_err(|e| corrupt(0, e.to_string()))?;
    let mut read = 0u64;
    loop {
        // The mcap reader can overflow on damaged lengths (a panic in debug builds): that is
        // damage too, reported as such. Only the reader is guarded, never the caller's `f`.
        let next = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stream.next()))
            .map_err(|_| corrupt(read, "unreadable record (the reader failed)".into()))?;
        let Some(m) = next else { break };
        match m {
            Ok(m) => {
                // Our writer numbers messages 0, 1, 2, … (`McapLog::write_raw`): a gap means
                // a damaged record was skipped as unknown.
                if u64::from(m.sequence) != read & u64::from(u32::MAX) {
                    return Err(RecordError::Corrupt {
                        path: path.to_path_buf(),
                        message: read,
                        topic: Some(m.channel.topic.clone()),
                        reason: format!(
                            "sequence number {} where {read} was expected (records lost)",
                            m.sequence
                        ),
                    });
                }
                let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
                read += 1;
                if !f(&m.channel.topic, schema, m.log_time, &m.data) {
                    return Ok(false);
                }
            }
            // Every record given is whole (a killed writer's cut-off tail is not given:
            // [`find_tail`]), so running out of bytes in one is damage too.
            Err(e) => return Err(corrupt(read, e.to_string())),
        }
    }
    Ok(finished)
}

/// Checks the data section CRC of a finished log (the Data End record's, computed by the
/// writer over every byte before it; MCAP spec). A CRC of 0 means "not computed".
fn check_data_section_crc(bytes: &[u8]) -> std::result::Result<(), String> {
    const FOOTER: usize = 1 + 8 + 8 + 8 + 4;
    const DATA_END: usize = 1 + 8 + 4;
    let magic = mcap::MAGIC.len();
    let footer = bytes
        .len()
        .checked_sub(magic + FOOTER)
        .filter(|&at| at >= magic && bytes[at] == 0x02)
        .ok_or("no footer record before the closing magic")?;
    let summary_start = u64::from_le_bytes(
        bytes[footer + 9..footer + 17]
            .try_into()
            .expect("invariant: 8 bytes"),
    );
    let data_end = if summary_start == 0 {
        footer.checked_sub(DATA_END)
    } else {
        usize::try_from(summary_start)
            .ok()
            .filter(|&s| s <= footer)
            .and_then(|s| s.checked_sub(DATA_END))
    }
    .filter(|&at| at >= magic && bytes[at] == 0x0F)
    .ok_or("no data end record where the footer points")?;
    let saved = u32::from_le_bytes(
        bytes[data_end + 9..data_end + 13]
            .try_into()
            .expect("invariant: 4 bytes"),
    );
    let calculated = crc32fast::hash(&bytes[..data_end]);
    if saved != 0 && saved != calculated {
        return Err(format!(
            "data section CRC mismatch (saved {saved:08x}, calculated {calculated:08x})"
        ));
    }
    Ok(())
}

/// Reads every message of a log in file order, including a log whose writer was killed: then
/// the messages up to the last flush are returned and `complete` is `false`.
///
/// # Errors
/// As [`for_each_raw`]; [`RecordError::Corrupt`] naming the topic for a message that is not
/// JSON.
pub fn read_messages(path: &Path) -> Result<(Vec<LoggedMessage>, bool), RecordError> {
    let mut out = Vec::new();
    let mut bad = None;
    let complete = for_each_raw(
        path,
        |topic, schema, log_time, data| match serde_json::from_slice(data) {
            Ok(json) => {
                out.push(LoggedMessage {
                    topic: topic.to_string(),
                    schema: schema.to_string(),
                    log_time,
                    json,
                });
                true
            }
            Err(e) => {
                bad = Some(RecordError::Corrupt {
                    path: path.to_path_buf(),
                    message: out.len() as u64,
                    topic: Some(topic.to_string()),
                    reason: format!("not JSON: {e}"),
                });
                false
            }
        },
    )?;
    match bad {
        Some(e) => Err(e),
        None => Ok((out, complete)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, JsonSchema)]
    struct Competence {
        env_steps: u64,
        per_task: Vec<f64>,
    }

    #[derive(Serialize, JsonSchema)]
    struct Note {
        text: String,
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cwyc-record-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join("log.mcap")
    }

    #[test]
    fn messages_and_schemas_round_trip() {
        let path = tmp("round-trip");
        let mut log = McapLog::create(&path, 100).unwrap();
        let c = log
            .channel::<Competence>("/competence", "cwyc.Competence")
            .unwrap();
        let n = log.channel::<Note>("/note", "cwyc.Note").unwrap();
        for i in 0..10u64 {
            log.write(
                c,
                i * 1000,
                &Competence {
                    env_steps: i,
                    per_task: vec![0.1 * i as f64, 0.5],
                },
            )
            .unwrap();
        }
        log.write(
            n,
            10_000,
            &Note {
                text: "done".into(),
            },
        )
        .unwrap();
        log.finish().unwrap();
        let (msgs, complete) = read_messages(&path).unwrap();
        assert!(complete);
        assert_eq!(msgs.len(), 11);
        assert_eq!(msgs[3].topic, "/competence");
        assert_eq!(msgs[3].schema, "cwyc.Competence");
        assert_eq!(msgs[3].log_time, 3000);
        assert_eq!(msgs[3].json["env_steps"], 3);
        assert_eq!(msgs[10].json["text"], "done");
        // The schema is a real JSON schema naming the fields.
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let schema = summary
            .schemas
            .values()
            .find(|s| s.name == "cwyc.Competence")
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert!(v["properties"]["per_task"].is_object(), "{v}");
        assert_eq!(schema.encoding, "jsonschema");

        // A raw copy of the first 7 messages reads back as those messages.
        let copy = tmp("raw-copy");
        let mut out = McapLog::create(&copy, 3).unwrap();
        let (c2, n2) = (
            out.channel::<Competence>("/competence", "cwyc.Competence")
                .unwrap(),
            out.channel::<Note>("/note", "cwyc.Note").unwrap(),
        );
        let mut copied = 0;
        let whole = for_each_raw(&path, |topic, _schema, t, data| {
            let ch = if topic == "/note" { n2 } else { c2 };
            out.write_raw(ch, t, data).unwrap();
            copied += 1;
            copied < 7
        })
        .unwrap();
        assert!(!whole, "stopped early");
        out.finish().unwrap();
        let (back, complete) = read_messages(&copy).unwrap();
        assert!(complete);
        assert_eq!(back, msgs[..7].to_vec());
    }

    #[test]
    fn a_killed_writer_leaves_every_flushed_message_readable() {
        let path = tmp("killed");
        let mut log = McapLog::create(&path, 7).unwrap();
        let c = log.channel::<Note>("/note", "cwyc.Note").unwrap();
        for i in 0..30 {
            log.write(
                c,
                i,
                &Note {
                    text: format!("m{i}"),
                },
            )
            .unwrap();
        }
        // Simulate SIGKILL: the writer never finishes and never drops.
        std::mem::forget(log);
        let (msgs, complete) = read_messages(&path).unwrap();
        assert!(!complete, "the file has no footer");
        assert_eq!(msgs.len(), 28, "four flushes of 7 messages each survive");
        assert_eq!(msgs[27].json["text"], "m27");
    }

    #[test]
    fn errors_name_the_file() {
        let bad = std::env::temp_dir().join("cwyc-record-no-such-dir/x/log.mcap");
        let e = McapLog::create(&bad, 1).err().unwrap().to_string();
        assert!(e.contains("cwyc-record-no-such-dir"), "{e}");
        let junk = tmp("junk");
        std::fs::write(&junk, b"not an mcap file").unwrap();
        assert!(read_messages(&junk).is_err());
    }

    fn small_log(name: &str, finish: bool) -> (PathBuf, Vec<LoggedMessage>) {
        let path = tmp(name);
        let mut log = McapLog::create(&path, 4).unwrap();
        let c = log
            .channel::<Competence>("/competence", "cwyc.Competence")
            .unwrap();
        for i in 0..12u64 {
            log.write(
                c,
                i,
                &Competence {
                    env_steps: i,
                    per_task: vec![0.25, 0.5],
                },
            )
            .unwrap();
        }
        if finish {
            log.finish().unwrap();
        } else {
            log.flush().unwrap();
            std::mem::forget(log);
        }
        let (msgs, complete) = read_messages(&path).unwrap();
        assert_eq!((msgs.len(), complete), (12, finish));
        (path, msgs)
    }

    /// A killed writer's log whose last chunk was begun and partly written to the file (the
    /// messages since the last flush outgrew the file buffer): 8 messages flushed, 6 more in
    /// the unfinished chunk.
    fn killed_mid_chunk(name: &str) -> (PathBuf, Vec<LoggedMessage>) {
        let path = tmp(name);
        let mut log = McapLog::create(&path, 1000).unwrap();
        let c = log.channel::<Note>("/note", "cwyc.Note").unwrap();
        for i in 0..14 {
            let pad = if i < 8 { 0 } else { 1500 };
            log.write(
                c,
                i,
                &Note {
                    text: format!("{i}{}", "x".repeat(pad)),
                },
            )
            .unwrap();
            if i == 7 {
                log.flush().unwrap();
            }
        }
        std::mem::forget(log);
        let (msgs, complete) = read_messages(&path).unwrap();
        assert_eq!((msgs.len(), complete), (8, false));
        let bytes = std::fs::read(&path).unwrap();
        assert!(
            find_tail(&bytes).is_ok_and(|t| t < bytes.len()),
            "the file ends inside a chunk"
        );
        (path, msgs)
    }

    /// Every single flipped byte of a finished or a killed writer's log is either reported or
    /// leaves the messages read unchanged: damage is never read as data, and never as a
    /// shorter log (a killed writer's log reads as all its flushed messages or is an error).
    #[test]
    fn a_flipped_byte_is_an_error_or_changes_nothing() {
        let logs = [
            small_log("flip-finished", true),
            small_log("flip-killed", false),
            killed_mid_chunk("flip-mid-chunk"),
        ];
        for (path, good) in logs {
            let bytes = std::fs::read(&path).unwrap();
            let (mut errors, mut same) = (0, 0);
            for at in 0..bytes.len() {
                let mut b = bytes.clone();
                b[at] ^= 0x10;
                std::fs::write(&path, &b).unwrap();
                match read_messages(&path) {
                    Err(_) => errors += 1,
                    Ok((msgs, _)) => {
                        assert_eq!(msgs, good, "byte {at} of {} changed the data", b.len());
                        same += 1;
                    }
                }
            }
            assert!(
                errors > bytes.len() / 20,
                "{}: {errors} errors, {same} unchanged",
                path.display()
            );
        }
    }

    /// Damage in a killed writer's log (the header's length, a chunk's opcode or length, a
    /// record the writer never writes) is an error saying so, not a short log.
    #[test]
    fn damage_in_a_killed_writers_log_is_not_read_as_its_cut_off_tail() {
        let (path, _) = small_log("killed-damage", false);
        let bytes = std::fs::read(&path).unwrap();
        for at in [12, 9, 8] {
            let mut b = bytes.clone();
            b[at] ^= 0x10;
            std::fs::write(&path, &b).unwrap();
            let e = read_messages(&path).unwrap_err().to_string();
            assert!(
                e.contains("corrupt") && e.contains("not a killed writer's cut-off tail"),
                "byte {at}: {e}"
            );
        }
        // A cut anywhere is still a short log.
        for len in [9, 12, 40, bytes.len() - 1] {
            std::fs::write(&path, &bytes[..len]).unwrap();
            let (_, complete) = read_messages(&path).unwrap();
            assert!(!complete);
        }
    }

    /// A log cut anywhere reads as a prefix of its messages, marked incomplete.
    #[test]
    fn a_truncated_log_reads_as_a_prefix() {
        let (path, good) = small_log("truncated", true);
        let bytes = std::fs::read(&path).unwrap();
        for len in mcap::MAGIC.len()..bytes.len() {
            std::fs::write(&path, &bytes[..len]).unwrap();
            let (msgs, complete) = read_messages(&path).unwrap();
            assert!(!complete || len == bytes.len());
            assert_eq!(msgs[..], good[..msgs.len()], "cut at {len}");
        }
    }

    #[test]
    fn a_message_that_is_not_json_is_an_error_naming_its_topic() {
        let path = tmp("not-json");
        let mut log = McapLog::create(&path, 4).unwrap();
        let c = log.channel::<Note>("/note", "cwyc.Note").unwrap();
        log.write(c, 0, &Note { text: "ok".into() }).unwrap();
        log.write_raw(c, 1, b"{not json").unwrap();
        log.finish().unwrap();
        let e = read_messages(&path).unwrap_err().to_string();
        assert!(e.contains("message #1") && e.contains("/note"), "{e}");
    }
}
