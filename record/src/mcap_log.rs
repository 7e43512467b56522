//! MCAP logs with Foxglove schemas (JSON encoding): joint states, compressed camera images,
//! object poses as frame transforms, events as log messages, episode metadata.
//!
//! Written outside the real-time path (from the loop's record and event queues); drops
//! counted by the loop arrive in every tick record and end up in the log's summary.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use control::{TickRecord, TimedEvent};

use crate::episode::EpisodeMeta;
use crate::error::{RecordError, Result};
pub use crate::log_messages::topics;
use crate::log_messages::{self as messages, Topic};

/// A new LZ4-chunked MCAP file at `path`.
fn open_writer(path: &Path) -> Result<mcap::Writer<BufWriter<File>>> {
    let file = File::create(path).map_err(|e| RecordError::io(path, e))?;
    mcap::WriteOptions::new()
        .profile("")
        .compression(Some(mcap::Compression::Lz4))
        .create(BufWriter::new(file))
        .map_err(|e| RecordError::invalid(path, format!("MCAP: {e}")))
}

/// An open MCAP log.
pub struct McapLog {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    image_schema: u16,
    sequence: u32,
    records_dropped: u64,
    messages: u64,
}

impl McapLog {
    /// Creates the file and registers the fixed channels.
    pub fn create(path: &Path) -> Result<McapLog> {
        let err = |e: mcap::McapError| RecordError::invalid(path, format!("MCAP: {e}"));
        let mut writer = open_writer(path)?;
        let mut channels = BTreeMap::new();
        let none = BTreeMap::new();
        for Topic { name, schema_name, schema } in
            [messages::JOINT_STATES, messages::EVENTS, messages::TF, messages::ROBOT_DESCRIPTION, messages::EPISODE]
        {
            let sid = writer.add_schema(schema_name, "jsonschema", schema.as_bytes()).map_err(err)?;
            let cid = writer.add_channel(sid, name, "json", &none).map_err(err)?;
            channels.insert(name.to_string(), cid);
        }
        let (image_name, image_schema) = messages::IMAGE_SCHEMA;
        let image_schema = writer.add_schema(image_name, "jsonschema", image_schema.as_bytes()).map_err(err)?;
        Ok(McapLog { path: path.into(), writer, channels, image_schema, sequence: 0, records_dropped: 0, messages: 0 })
    }

    fn write(&mut self, topic: &str, time_ns: u64, value: &serde_json::Value) -> Result<()> {
        let Some(&channel_id) = self.channels.get(topic) else {
            return Err(RecordError::invalid(&self.path, format!("no channel {topic}")));
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.messages += 1;
        let bytes = serde_json::to_vec(value).map_err(|e| RecordError::invalid(&self.path, e.to_string()))?;
        self.writer
            .write_to_known_channel(&header, &bytes)
            .map_err(|e| RecordError::invalid(&self.path, format!("MCAP: {e}")))
    }

    /// Logs one tick record as joint states.
    pub fn log_tick(&mut self, r: &TickRecord) -> Result<()> {
        self.records_dropped = self.records_dropped.max(r.records_dropped);
        self.write(topics::JOINT_STATES, r.time_ns, &messages::joint_states(r))
    }

    /// Logs one loop event as a foxglove.Log message ([`messages::event`]).
    pub fn log_event(&mut self, e: &TimedEvent) -> Result<()> {
        self.write(topics::EVENTS, e.time_ns, &messages::event(e))
    }

    /// Logs a foxglove.Log message from `name` (level: 2 info, 3 warning, 4 error; `line`
    /// carries the tick where one applies).
    pub fn log_message(&mut self, time_ns: u64, level: u8, name: &str, message: &str, line: u64) -> Result<()> {
        self.write(topics::EVENTS, time_ns, &messages::log(time_ns, level, name, message, line))
    }

    /// Logs object poses (world frame: position m, quaternion xyzw) as frame transforms.
    pub fn log_objects(&mut self, time_ns: u64, objects: &[(String, [f64; 3], [f64; 4])]) -> Result<()> {
        self.write(topics::TF, time_ns, &messages::objects(time_ns, objects))
    }

    /// Logs frame transforms `(parent, child, translation m, rotation xyzw)` (the arms'
    /// links from forward kinematics).
    pub fn log_transforms<'a>(
        &mut self,
        time_ns: u64,
        items: impl IntoIterator<Item = (&'a str, &'a str, [f64; 3], [f64; 4])>,
    ) -> Result<()> {
        self.write(topics::TF, time_ns, &messages::transforms(time_ns, items))
    }

    /// Logs the station's URDF on `/robot_description` (once, at the start, is enough for
    /// a file: a player keeps the latest message).
    pub fn log_robot_description(&mut self, time_ns: u64, urdf: &str) -> Result<()> {
        self.write(topics::ROBOT_DESCRIPTION, time_ns, &messages::robot_description(urdf))
    }

    /// Logs an encoded camera image (`format`: `png` or `jpeg`) on `/camera/<name>`.
    pub fn log_image(&mut self, camera: &str, time_ns: u64, format: &str, data: &[u8]) -> Result<()> {
        let topic = format!("{}{camera}", topics::CAMERA_PREFIX);
        if !self.channels.contains_key(&topic) {
            let cid = self
                .writer
                .add_channel(self.image_schema, &topic, "json", &BTreeMap::new())
                .map_err(|e| RecordError::invalid(&self.path, format!("MCAP: {e}")))?;
            self.channels.insert(topic.clone(), cid);
        }
        self.write(&topic, time_ns, &messages::image(camera, time_ns, format, data))
    }

    /// Logs the episode's metadata.
    pub fn log_episode(&mut self, time_ns: u64, meta: &EpisodeMeta) -> Result<()> {
        self.write(topics::EPISODE, time_ns, &messages::episode(meta))
    }

    /// Finishes the file (summary, index, footer) and reports messages written and
    /// records the loop dropped.
    pub fn finish(mut self) -> Result<(u64, u64)> {
        let mut meta = BTreeMap::new();
        meta.insert("records_dropped".to_string(), self.records_dropped.to_string());
        meta.insert("messages".to_string(), self.messages.to_string());
        let err = |e: mcap::McapError| RecordError::invalid(&self.path, format!("MCAP: {e}"));
        self.writer
            .write_metadata(&mcap::records::Metadata { name: "embodirsi".into(), metadata: meta })
            .map_err(err)?;
        self.writer.finish().map_err(|e| RecordError::invalid(&self.path, format!("MCAP: {e}")))?;
        Ok((self.messages, self.records_dropped))
    }
}

/// What [`recover`] salvaged.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct RecoverReport {
    /// Messages copied.
    pub messages: u64,
    /// True when the input read to its end (it was not damaged).
    pub input_complete: bool,
}

/// The MCAP magic every file starts with.
const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Largest uncompressed chunk `recover` takes, bytes (our recorder's chunks are under
/// 1 MiB).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// MCAP's chunk record opcode.
const CHUNK_OPCODE: u8 = 0x06;

/// Whether a chunk record's body (after opcode and length) can be handed to the mcap
/// crate: its declared uncompressed size at most [`MAX_CHUNK_BYTES`], its records
/// decompress (none or lz4) to that size, and each record inside fits in what is left.
/// The mcap crate reserves whatever an inner record claims before checking it (4e18
/// bytes aborted the process; found by fuzzing), so the lengths are checked here first.
fn chunk_is_sound(body: &[u8]) -> bool {
    let u64_at = |at: usize| body.get(at..at + 8).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes);
    let u32_at = |at: usize| body.get(at..at + 4).and_then(|b| b.try_into().ok()).map(u32::from_le_bytes);
    // Message start and end time, uncompressed size, uncompressed CRC, compression, records.
    let Some(size) = u64_at(16).filter(|s| *s <= MAX_CHUNK_BYTES) else { return false };
    let Some(name_len) = u32_at(28).map(|n| n as usize) else { return false };
    let Some(compression) = body.get(32..32 + name_len) else { return false };
    let at = 32 + name_len;
    let Some(records_len) = u64_at(at).and_then(|n| usize::try_from(n).ok()) else { return false };
    let Some(records) = at.checked_add(8 + records_len).and_then(|end| body.get(at + 8..end)) else { return false };
    let plain = match compression {
        b"" => records.to_vec(),
        b"lz4" => {
            use std::io::Read;
            let Ok(decoder) = lz4::Decoder::new(records) else { return false };
            let mut out = Vec::new();
            if decoder.take(size + 1).read_to_end(&mut out).is_err() {
                return false;
            }
            out
        }
        _ => return false,
    };
    if plain.len() as u64 != size {
        return false;
    }
    let mut at = 0;
    while at < plain.len() {
        let Some(len) = plain.get(at + 1..at + 9).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes) else {
            return false;
        };
        match usize::try_from(len).ok().and_then(|l| (at + 9).checked_add(l)) {
            Some(end) if end <= plain.len() && fields_fit(plain[at], &plain[at + 9..end]) => at = end,
            _ => return false,
        }
    }
    true
}

/// A length-prefixed or fixed field of an MCAP record, for [`fields_fit`].
#[derive(Clone, Copy)]
enum Field {
    /// Fixed size, bytes.
    Fixed(usize),
    /// u32 length, then that many bytes (strings, maps, arrays, schema data).
    Prefixed32,
    /// u64 length, then that many bytes (attachment data, chunk records).
    Prefixed64,
    /// u32 byte length, then string-to-string entries (each a u32-prefixed key and value)
    /// that fill it exactly.
    StringMap,
}

/// The fields of each record type that carries a length-prefixed field (MCAP spec), up
/// to the last such field; the others are fixed-size or opaque.
fn layout(opcode: u8) -> &'static [Field] {
    use Field::*;
    match opcode {
        0x01 => &[Prefixed32, Prefixed32],                        // header: profile, library
        0x03 => &[Fixed(2), Prefixed32, Prefixed32, Prefixed32],  // schema
        0x04 => &[Fixed(4), Prefixed32, Prefixed32, StringMap],   // channel
        0x06 => &[Fixed(28), Prefixed32, Prefixed64],             // chunk
        0x07 => &[Fixed(2), Prefixed32],                          // message index
        0x08 => &[Fixed(32), Prefixed32, Fixed(8), Prefixed32],   // chunk index
        0x09 => &[Fixed(16), Prefixed32, Prefixed32, Prefixed64], // attachment
        0x0A => &[Fixed(40), Prefixed32, Prefixed32],             // attachment index
        0x0B => &[Fixed(42), Prefixed32],                         // statistics
        0x0C => &[Prefixed32, StringMap],                         // metadata
        0x0D => &[Fixed(16), Prefixed32],                         // metadata index
        _ => &[],
    }
}

/// Whether every length-prefixed field of a record fits in its body: the mcap crate
/// allocates what a field claims before checking it against the record (a header whose
/// 24-byte record claimed a 2.3 GB library string; found by fuzzing).
fn fields_fit(opcode: u8, body: &[u8]) -> bool {
    let mut at = 0usize;
    for field in layout(opcode) {
        let (prefix, len) = match field {
            Field::Fixed(n) => (0, Some(*n as u64)),
            Field::Prefixed32 | Field::StringMap => {
                (4, body.get(at..at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64))
            }
            Field::Prefixed64 => (8, body.get(at..at + 8).and_then(|b| b.try_into().ok()).map(u64::from_le_bytes)),
        };
        match len.and_then(|l| usize::try_from(l).ok()).and_then(|l| (at + prefix).checked_add(l)) {
            Some(end) if end <= body.len() => {
                // A map's keys and values are allocated from their own lengths (a 42-byte
                // map whose key claimed 3.6 GB; found by fuzzing).
                if matches!(field, Field::StringMap) && !fields_tile(&body[at + prefix..end]) {
                    return false;
                }
                at = end;
            }
            _ => return false,
        }
    }
    true
}

/// Whether `bytes` is a whole number of u32-prefixed strings, none claiming more than is
/// left.
fn fields_tile(bytes: &[u8]) -> bool {
    let mut at = 0usize;
    while at < bytes.len() {
        let Some(len) = bytes.get(at..at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize) else {
            return false;
        };
        match (at + 4).checked_add(len) {
            Some(end) if end <= bytes.len() => at = end,
            _ => return false,
        }
    }
    true
}

/// The length of `bytes` that holds whole top-level records: each record's length is
/// checked against what is left before anything reads it (a length of u64::MAX once
/// panicked inside the mcap crate), and each chunk's inside ([`chunk_is_sound`]); the
/// first record that fails ends the file.
fn whole_records(bytes: &[u8]) -> usize {
    let mut at = MCAP_MAGIC.len();
    while let Some(header) = bytes.get(at..at + 9) {
        let len = u64::from_le_bytes(header[1..9].try_into().unwrap_or([0xff; 8]));
        let end = match usize::try_from(len).ok().and_then(|l| (at + 9).checked_add(l)) {
            Some(end) if end <= bytes.len() => end,
            _ => break,
        };
        let body = &bytes[at + 9..end];
        if !fields_fit(header[0], body) || (header[0] == CHUNK_OPCODE && !chunk_is_sound(body)) {
            break;
        }
        at = end;
    }
    // A finished file ends in the magic again, after its footer record.
    if bytes.get(at..) == Some(&MCAP_MAGIC[..]) { bytes.len() } else { at }
}

/// Salvages an MCAP file cut short (a killed recorder): copies every message of every
/// complete chunk, in order, into a new, finished file, written whole or not at all
/// (a temporary file renamed over `output`, its folder synced). A file that is not MCAP
/// (no magic), or whose first record is already damaged, is an error, not "0 messages".
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport> {
    let bytes = std::fs::read(input).map_err(|e| RecordError::io(input, e))?;
    if !bytes.starts_with(MCAP_MAGIC) {
        return Err(RecordError::invalid(input, "not an MCAP file (it does not start with the MCAP magic)"));
    }
    let whole = whole_records(&bytes);
    let options = mcap::read::Options::IgnoreEndMagic | mcap::read::Options::ValidateChunkCrcs;
    let stream = mcap::MessageStream::new_with_options(&bytes[..whole], options)
        .map_err(|e| RecordError::invalid(input, format!("not an MCAP file: {e}")))?;
    let tmp = output.with_extension("mcap.tmp");
    let err = |e: mcap::McapError| RecordError::invalid(output, format!("MCAP: {e}"));
    let mut writer = open_writer(&tmp)?;
    let mut messages = 0;
    let mut input_complete = whole == bytes.len();
    // A chunk's own records are the mcap crate's to parse: should it panic on one,
    // that record ends what can be trusted, as a damaged one does.
    let copied = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| -> Result<bool> {
        for message in stream {
            match message {
                Ok(m) => {
                    writer.write(&m).map_err(err)?;
                    messages += 1;
                }
                // The first damaged record ends what can be trusted.
                Err(_) => return Ok(false),
            }
        }
        Ok(true)
    }));
    match copied {
        Ok(Ok(read_to_end)) => input_complete &= read_to_end,
        Ok(Err(e)) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        Err(_) => input_complete = false,
    }
    if messages == 0 && !input_complete {
        let _ = std::fs::remove_file(&tmp);
        return Err(RecordError::invalid(input, "no readable message: the file is damaged from its first record on"));
    }
    writer.finish().map_err(err)?;
    drop(writer);
    File::open(&tmp).and_then(|f| f.sync_all()).map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, output).map_err(|e| RecordError::io(output, e))?;
    crate::durable::sync_parent(output)?;
    Ok(RecoverReport { messages, input_complete })
}
