//! The flight-recording file: MCAP (https://mcap.dev), so that standard tools list and slice it.
//! It holds the configuration in force (both files' text, in a `quadpipe.config` metadata
//! record written before any message) and one message per control cycle on `control/record`,
//! with log time = when control sent it and publish time = the time the cycle gave `step`.
//! A message is a [`CycleRecord`] as laid out in memory (`#[repr(C)]`, this machine's byte
//! order) without its unused sample slots: the fields up to `left_out`, the samples kept of each
//! input, then the outputs. A typical cycle takes no new sample, so that is ~0.7 KiB instead
//! of the record's 12.5 KiB. Beside them, every 10th cycle as JSON on `control/telemetry`
//! ([`super::flight_view`]), for tools that know no quadpipe layout, and a keyframe of the
//! flight core's state once a second on `control/keyframe` (the cycle, the build's fingerprint,
//! the hash of the core's configuration, the keyframe's checksum, then the state in postcard),
//! each after the record of its cycle (or, where that record was lost, before the next).

use super::flight_view as view;
use mcap::records::{op, Record};
pub use quadpipe_shared::config::ConfigTexts;
use quadpipe_shared::keyframe::{Keyframe, KEYFRAME_BYTES};
use quadpipe_shared::record::CycleRecord;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};

const CONFIG_METADATA: &str = "quadpipe.config";
const SCHEMA_NAME: &str = "quadpipe.CycleRecord";
/// Not a well-known MCAP encoding: the raw bytes of a `#[repr(C)]` struct.
const ENCODING: &str = "x-quadpipe-repr-c";
const KEYFRAME_SCHEMA_NAME: &str = "quadpipe.Keyframe";
/// The cycle (u64, little-endian), the 32-byte build fingerprint, the core's configuration
/// (u64, little-endian), the keyframe's checksum (u64, little-endian), then the postcard state.
const KEYFRAME_ENCODING: &str = "x-quadpipe-keyframe";
const KEYFRAME_SCHEMA: &str = "quadpipe Keyframe (shared/src/keyframe.rs): the flight core's state after the cycle; \
     u64 little-endian cycle, 32-byte build fingerprint, u64 little-endian hash of the core's configuration, \
     u64 little-endian CRC-32 of the keyframe, then the Pipeline in postcard";
/// Bytes of a keyframe message before its state.
const KEYFRAME_HEAD: usize = 8 + 32 + 8 + 8;

/// The configuration's texts as the `quadpipe.config` metadata record holds them.
fn config_metadata(texts: &ConfigTexts) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("system_file".into(), texts.system_file.display().to_string()),
        ("system_toml".into(), texts.system_toml.clone()),
        ("profile_file".into(), texts.profile_file.display().to_string()),
        ("profile_toml".into(), texts.profile_toml.clone()),
    ])
}

fn config_from_metadata(m: &BTreeMap<String, String>) -> Option<ConfigTexts> {
    Some(ConfigTexts {
        system_file: PathBuf::from(m.get("system_file")?),
        system_toml: m.get("system_toml")?.clone(),
        profile_file: PathBuf::from(m.get("profile_file")?),
        profile_toml: m.get("profile_toml")?.clone(),
    })
}

pub struct FlightWriter {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channel: u16,
    view_channel: u16,
    keyframe_channel: u16,
    buffer: Vec<u8>,
    pub path: PathBuf,
}

impl FlightWriter {
    #[cfg(test)]
    pub fn create(path: &Path, config: &ConfigTexts) -> Result<Self, String> {
        let file = std::fs::File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        Self::on_file(file, path, config)
    }

    /// Writes the recording into `file`, created at `path` (empty) beforehand: a recorder
    /// claims its path at once but writes the configuration only once control has sent it.
    pub fn on_file(file: File, path: &Path, config: &ConfigTexts) -> Result<Self, String> {
        let fail = |e: mcap::McapError| format!("{}: {e}", path.display());
        let mut writer = mcap::WriteOptions::new()
            .profile("quadpipe")
            .library(concat!("quadpipe ", env!("CARGO_PKG_VERSION")))
            .compression(None)
            // Every message its own record, in order: a run that dies leaves a readable prefix.
            .use_chunks(false)
            .create(BufWriter::new(file))
            .map_err(fail)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: CONFIG_METADATA.into(),
                metadata: config_metadata(config),
            })
            .map_err(fail)?;
        let schema = schema_text();
        let schema = writer.add_schema(SCHEMA_NAME, ENCODING, schema.as_bytes()).map_err(fail)?;
        let channel =
            writer.add_channel(schema, quadpipe_shared::ipc::RECORD.name, ENCODING, &BTreeMap::new()).map_err(fail)?;
        let view_schema = serde_json::to_vec(&view::schema()).map_err(|e| format!("{}: {e}", path.display()))?;
        let view_schema = writer.add_schema(view::SCHEMA_NAME, "jsonschema", &view_schema).map_err(fail)?;
        let every = BTreeMap::from([("every_nth_cycle".to_string(), view::VIEW_EVERY.to_string())]);
        let view_channel = writer.add_channel(view_schema, view::TOPIC, "json", &every).map_err(fail)?;
        let keyframe_schema =
            writer.add_schema(KEYFRAME_SCHEMA_NAME, KEYFRAME_ENCODING, KEYFRAME_SCHEMA.as_bytes()).map_err(fail)?;
        let keyframe_channel = writer
            .add_channel(keyframe_schema, quadpipe_shared::ipc::KEYFRAME.name, KEYFRAME_ENCODING, &BTreeMap::new())
            .map_err(fail)?;
        Ok(Self {
            writer,
            channel,
            view_channel,
            keyframe_channel,
            buffer: Vec::with_capacity(std::mem::size_of::<CycleRecord>()),
            path: path.to_path_buf(),
        })
    }

    pub fn write(&mut self, record: &CycleRecord) -> Result<(), String> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: record.seq as u32,
            log_time: record.stamp_ns,
            publish_time: record.now_ns,
        };
        encode(record, &mut self.buffer);
        let fail = |e: mcap::McapError| format!("{}: {e}", self.path.display());
        self.writer.write_to_known_channel(&header, &self.buffer).map_err(fail)?;
        if view::is_viewed(record) {
            self.buffer.clear();
            serde_json::to_writer(&mut self.buffer, &view::view(record))
                .map_err(|e| format!("{}: {e}", self.path.display()))?;
            let header = mcap::records::MessageHeader {
                channel_id: self.view_channel,
                sequence: (record.seq / view::VIEW_EVERY) as u32,
                ..header
            };
            self.writer.write_to_known_channel(&header, &self.buffer).map_err(fail)?;
        }
        Ok(())
    }

    /// Writes a keyframe: after the record of its cycle, or, where that was lost, before the
    /// next record (a replay reads them in order).
    pub fn write_keyframe(&mut self, keyframe: &Keyframe) -> Result<(), String> {
        let header = mcap::records::MessageHeader {
            channel_id: self.keyframe_channel,
            sequence: keyframe.seq as u32,
            log_time: keyframe.stamp_ns,
            publish_time: keyframe.stamp_ns,
        };
        self.buffer.clear();
        self.buffer.extend_from_slice(&keyframe.seq.to_le_bytes());
        self.buffer.extend_from_slice(&keyframe.fingerprint);
        self.buffer.extend_from_slice(&keyframe.core_config.to_le_bytes());
        self.buffer.extend_from_slice(&keyframe.checksum.to_le_bytes());
        self.buffer.extend_from_slice(keyframe.state_bytes());
        self.writer.write_to_known_channel(&header, &self.buffer).map_err(|e| format!("{}: {e}", self.path.display()))
    }

    pub fn finish(mut self) -> Result<(), String> {
        let path = self.path.display().to_string();
        self.writer.finish().map_err(|e| format!("{path}: {e}"))?;
        use std::io::Write;
        self.writer.into_inner().flush().map_err(|e| format!("{path}: {e}"))
    }
}

/// What the schema record says: enough for a reader to refuse a layout it does not know.
fn schema_text() -> String {
    format!(
        "quadpipe CycleRecord (shared/src/record.rs), #[repr(C)], {} bytes, {}-endian, \
         without the unused slots of poses, rc, servo and tune",
        std::mem::size_of::<CycleRecord>(),
        if cfg!(target_endian = "little") { "little" } else { "big" }
    )
}

/// Bytes of the fields before the first sample array (`stamp_ns` .. `left_out`).
const HEADER_BYTES: usize = std::mem::offset_of!(CycleRecord, poses);

/// Samples of each input a record holds, from its counts (bounded by the arrays).
fn kept(r: &CycleRecord) -> [usize; 4] {
    let caps = [r.poses.len(), r.rc.len(), r.servo.len(), r.tune.len()];
    std::array::from_fn(|i| (r.counts[i].saturating_sub(r.left_out[i]) as usize).min(caps[i]))
}

pub(crate) fn encode(r: &CycleRecord, out: &mut Vec<u8>) {
    use bytemuck::{bytes_of, cast_slice};
    let k = kept(r);
    out.clear();
    out.extend_from_slice(&bytes_of(r)[..HEADER_BYTES]);
    out.extend_from_slice(cast_slice(&r.poses[..k[0]]));
    out.extend_from_slice(cast_slice(&r.rc[..k[1]]));
    out.extend_from_slice(cast_slice(&r.servo[..k[2]]));
    out.extend_from_slice(cast_slice(&r.tune[..k[3]]));
    out.extend_from_slice(bytes_of(&r.pwm));
    out.extend_from_slice(bytes_of(&r.servo_goal));
    out.extend_from_slice(bytes_of(&r.telemetry));
}

fn decode(bytes: &[u8]) -> Option<CycleRecord> {
    fn take<T: bytemuck::Pod>(bytes: &[u8], at: &mut usize, into: &mut [T]) -> Option<()> {
        let n = std::mem::size_of_val(into);
        let from = bytes.get(*at..*at + n)?;
        bytemuck::cast_slice_mut::<T, u8>(into).copy_from_slice(from);
        *at += n;
        Some(())
    }
    let mut r = CycleRecord::default();
    bytemuck::bytes_of_mut(&mut r)[..HEADER_BYTES].copy_from_slice(bytes.get(..HEADER_BYTES)?);
    let k = kept(&r);
    let mut at = HEADER_BYTES;
    take(bytes, &mut at, &mut r.poses[..k[0]])?;
    take(bytes, &mut at, &mut r.rc[..k[1]])?;
    take(bytes, &mut at, &mut r.servo[..k[2]])?;
    take(bytes, &mut at, &mut r.tune[..k[3]])?;
    take(bytes, &mut at, std::slice::from_mut(&mut r.pwm))?;
    take(bytes, &mut at, std::slice::from_mut(&mut r.servo_goal))?;
    take(bytes, &mut at, std::slice::from_mut(&mut r.telemetry))?;
    (at == bytes.len()).then_some(r)
}

fn decode_keyframe(bytes: &[u8]) -> Option<Keyframe> {
    let state = bytes.get(KEYFRAME_HEAD..).filter(|s| !s.is_empty() && s.len() <= KEYFRAME_BYTES)?;
    let mut k = Keyframe {
        seq: u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?),
        fingerprint: bytes.get(8..40)?.try_into().ok()?,
        core_config: u64::from_le_bytes(bytes.get(40..48)?.try_into().ok()?),
        checksum: u64::from_le_bytes(bytes.get(48..KEYFRAME_HEAD)?.try_into().ok()?),
        len: state.len() as u64,
        ..Keyframe::default()
    };
    k.state[..state.len()].copy_from_slice(state);
    Some(k)
}

/// What a recording holds, in file order.
pub enum Item<'a> {
    Cycle(&'a CycleRecord),
    Keyframe(&'a Keyframe),
    /// A keyframe this build cannot hold (a larger one, from another build) or a damaged one:
    /// why. The reading goes on.
    UnreadableKeyframe(String),
    /// A record whose framing is intact but which does not parse, or a cycle record that does
    /// not decode (`cycle`: its message's sequence, the low 32 bits of the cycle it says it is
    /// of): why. The reading goes on.
    Damaged {
        cycle: Option<u32>,
        why: String,
    },
}

/// A recording, read record by record from disk (never whole: an hour of flight is ~2.6 GB).
pub struct FlightFile {
    pub path: PathBuf,
}

/// The records a reader parses; the others (indexes, statistics, attachments, …) are skipped
/// unparsed, so that a damaged one cannot trip up the parser.
const PARSED: [u8; 4] = [op::SCHEMA, op::CHANNEL, op::MESSAGE, op::METADATA];
/// No record this reader parses is near this long (the configuration is a few KiB).
const MAX_PARSED_BODY: u64 = 16 << 20;
/// A chunk is read whole; standard writers make them of a few MiB.
const MAX_CHUNK_BODY: u64 = 256 << 20;

/// A record of a [`PARSED`] kind, or why it does not parse.
fn parse(op: u8, body: &[u8]) -> Result<Record<'_>, String> {
    mcap::parse_record(op, body).map_err(|e| format!("a damaged record (opcode {op:#04x}): {e}"))
}

/// A chunk record's compression and records (MCAP spec: message start and end times, the
/// uncompressed size and CRC, the compression as a u32-length string, the records as a
/// u64-length byte array).
fn chunk_records(body: &[u8]) -> Option<(&str, &[u8])> {
    let compression_len = u32::from_le_bytes(body.get(28..32)?.try_into().ok()?) as usize;
    let compression_end = 32usize.checked_add(compression_len)?;
    let compression = std::str::from_utf8(body.get(32..compression_end)?).ok()?;
    let records_len = u64::from_le_bytes(body.get(compression_end..compression_end + 8)?.try_into().ok()?);
    let records = body.get(compression_end + 8..)?;
    (records.len() as u64 == records_len).then_some((compression, records))
}

impl FlightFile {
    pub fn open(path: &Path) -> Result<Self, String> {
        use std::os::unix::fs::FileTypeExt;
        // A pipe or device would give its bytes to the first of the several reads a recording
        // takes; a directory is refused by the read.
        let kind = std::fs::metadata(path).map(|m| m.file_type());
        if kind.is_ok_and(|k| k.is_fifo() || k.is_socket() || k.is_char_device() || k.is_block_device()) {
            return Err(format!(
                "{}: not a regular file: a recording is read more than once, so give the file itself",
                path.display()
            ));
        }
        let file = Self { path: path.to_path_buf() };
        file.reader()?;
        Ok(file)
    }

    fn reader(&self) -> Result<BufReader<File>, String> {
        let f = File::open(&self.path).map_err(|e| format!("cannot read {}: {e}", self.path.display()))?;
        let mut r = BufReader::with_capacity(1 << 16, f);
        let mut magic = [0u8; 8];
        match read_full(&mut r, &mut magic).map_err(|e| format!("cannot read {}: {e}", self.path.display()))? {
            // A recorder claims its file at once but writes it only once control has sent its
            // configuration or a record.
            0 => Err(format!(
                "{}: empty: its recorder stopped before control sent anything (nothing was recorded)",
                self.path.display()
            )),
            8 if magic == mcap::MAGIC => Ok(r),
            _ => Err(format!("{}: not an MCAP file (it does not start with the MCAP magic)", self.path.display())),
        }
    }

    /// Calls `each` with every record of a [`PARSED`] kind, in file order, those inside an
    /// uncompressed chunk as if they were top level, until it answers false or fails (its error
    /// is returned). A record whose framing is intact but whose body does not parse is passed on
    /// as `Err(why)` and the reading goes on. The framing (an opcode byte, a little-endian u64
    /// length, the body) is read here rather than by the mcap crate's readers, which, told to
    /// accept a file without its end, spin on junk.
    fn scan(&self, mut each: impl FnMut(Result<Record<'_>, String>) -> Result<bool, String>) -> Result<Cut, String> {
        let io_err = |e: std::io::Error| format!("cannot read {}: {e}", self.path.display());
        let mut r = self.reader()?;
        let mut body = Vec::new();
        loop {
            let mut head = [0u8; 9];
            match read_full(&mut r, &mut head).map_err(io_err)? {
                9 => {}
                0 => return Ok(Cut::Truncated("the file ends without its footer (its writer died?)".into())),
                _ => return Ok(Cut::Truncated("the file ends inside a record".into())),
            }
            let (op, len) = (head[0], u64::from_le_bytes(head[1..].try_into().unwrap_or_default()));
            if op == op::FOOTER {
                return footer_to_the_end(&mut r, len).map_err(io_err);
            }
            if op != op::CHUNK && !PARSED.contains(&op) {
                if std::io::copy(&mut (&mut r).take(len), &mut std::io::sink()).map_err(io_err)? < len {
                    return Ok(Cut::Truncated("the file ends inside a record".into()));
                }
                continue;
            }
            let most = if op == op::CHUNK { MAX_CHUNK_BODY } else { MAX_PARSED_BODY };
            if len > most {
                return Ok(Cut::Damaged(format!("a record (opcode {op:#04x}) claims {len} bytes")));
            }
            body.resize(len as usize, 0);
            if read_full(&mut r, &mut body).map_err(io_err)? < body.len() {
                return Ok(Cut::Truncated("the file ends inside a record".into()));
            }
            let go_on = match op {
                op::CHUNK => self.scan_chunk(&body, &mut each)?,
                _ => each(parse(op, &body))?,
            };
            if !go_on {
                return Ok(Cut::Stopped);
            }
        }
    }

    /// Passes the records of a chunk to `each` as [`Self::scan`] does; answers whether to go on.
    /// A compressed chunk is refused: this reader has no decompressor.
    fn scan_chunk(
        &self,
        body: &[u8],
        each: &mut impl FnMut(Result<Record<'_>, String>) -> Result<bool, String>,
    ) -> Result<bool, String> {
        let Some((compression, records)) = chunk_records(body) else {
            return each(Err("a damaged chunk record (its header does not parse)".into()));
        };
        if !compression.is_empty() {
            return Err(format!(
                "{}: its records are in chunks compressed with {compression:?}, which quadpipe does not \
                 decompress; `mcap convert {} OUT.mcap --compression none` (or `mcap recover ... \
                 --compression none`) writes an uncompressed copy it reads",
                self.path.display(),
                self.path.display()
            ));
        }
        let mut at = 0;
        while at < records.len() {
            let Some((op, record)) = records.get(at..at + 9).and_then(|head| {
                let len = u64::from_le_bytes(head[1..].try_into().ok()?);
                let end = (at + 9).checked_add(usize::try_from(len).ok()?)?;
                Some((head[0], records.get(at + 9..end)?))
            }) else {
                return each(Err("a damaged chunk: a record in it claims more bytes than the chunk holds".into()));
            };
            at += 9 + record.len();
            if PARSED.contains(&op) && !each(parse(op, record))? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    pub fn config(&self) -> Result<ConfigTexts, String> {
        let mut found = None;
        let mut damage = None;
        self.scan(|record| match record {
            Ok(Record::Metadata(m)) if m.name == CONFIG_METADATA => {
                found = Some(config_from_metadata(&m.metadata));
                Ok(false)
            }
            // Written before any message: a message first means there is none.
            Ok(Record::Message { .. }) => Ok(false),
            Ok(_) => Ok(true),
            Err(why) => {
                damage.get_or_insert(why);
                Ok(true)
            }
        })?;
        match (found, damage) {
            (Some(Some(texts)), _) => Ok(texts),
            (Some(None), _) => Err(format!("{}: metadata {CONFIG_METADATA} is incomplete", self.path.display())),
            (None, Some(why)) => Err(format!(
                "{}: no {CONFIG_METADATA} metadata could be read ({why}): damaged, or not a quadpipe flight recording",
                self.path.display()
            )),
            (None, None) => {
                Err(format!("{}: no {CONFIG_METADATA} metadata: not a quadpipe flight recording", self.path.display()))
            }
        }
    }

    /// Calls `each` with every cycle record in file order, until it answers false. A channel
    /// of cycle records whose schema is not this build's layout is an error (nothing of it is
    /// decoded); a damaged record is passed over.
    #[cfg(test)]
    pub fn for_each_cycle(&self, mut each: impl FnMut(&CycleRecord) -> bool) -> Result<Cut, String> {
        self.for_each(|item| match item {
            Item::Cycle(record) => each(record),
            Item::Keyframe(_) | Item::UnreadableKeyframe(_) | Item::Damaged { .. } => true,
        })
    }

    /// [`Self::for_each_cycle`], with the keyframes between the records and the damaged records
    /// passed over. (A keyframe of another build is passed on: [`Keyframe::pipeline`] refuses
    /// it; one that does not fit this build's [`Keyframe`] is passed on as unreadable.)
    pub fn for_each(&self, mut each: impl FnMut(Item<'_>) -> bool) -> Result<Cut, String> {
        let expected_schema = schema_text();
        let mut schemas = BTreeMap::new();
        let mut channels = std::collections::BTreeSet::new();
        // Keyframe schemas and channels, and whether each is laid out as this build's.
        let mut keyframe_schemas = BTreeMap::new();
        let mut keyframe_channels = BTreeMap::new();
        self.scan(|record| match record {
            Err(why) => Ok(each(Item::Damaged { cycle: None, why })),
            Ok(record) => match record {
            Record::Schema { header, data } if header.name == KEYFRAME_SCHEMA_NAME => {
                let ours = header.encoding == KEYFRAME_ENCODING && *data == *KEYFRAME_SCHEMA.as_bytes();
                keyframe_schemas.insert(header.id, ours);
                Ok(true)
            }
            Record::Channel(c)
                if c.topic == quadpipe_shared::ipc::KEYFRAME.name && keyframe_schemas.contains_key(&c.schema_id) =>
            {
                let ours = keyframe_schemas[&c.schema_id] && c.message_encoding == KEYFRAME_ENCODING;
                keyframe_channels.insert(c.id, ours);
                Ok(true)
            }
            Record::Schema { header, data } => {
                let ours = header.name == SCHEMA_NAME && header.encoding == ENCODING;
                schemas.insert(header.id, (ours && *data == *expected_schema.as_bytes(), String::from_utf8_lossy(&data).into_owned()));
                Ok(true)
            }
            Record::Channel(c) if c.topic == quadpipe_shared::ipc::RECORD.name => match schemas.get(&c.schema_id) {
                Some((true, _)) if c.message_encoding == ENCODING => {
                    channels.insert(c.id);
                    Ok(true)
                }
                other => Err(format!(
                    "{}: its {} records are not laid out as this quadpipe's (recorded: {:?}; this build: {expected_schema:?})",
                    self.path.display(),
                    c.topic,
                    other.map_or("no schema", |(_, text)| text.as_str()),
                )),
            },
            Record::Message { header, data } if keyframe_channels.contains_key(&header.channel_id) => {
                let ours = keyframe_channels[&header.channel_id];
                match decode_keyframe(&data).filter(|_| ours) {
                    Some(keyframe) => Ok(each(Item::Keyframe(&keyframe))),
                    None => Ok(each(Item::UnreadableKeyframe(format!(
                        "keyframe message {} ({} bytes): not a keyframe this build can hold{}",
                        header.sequence,
                        data.len(),
                        if ours { "" } else { " (its schema is not this build's layout)" }
                    )))),
                }
            }
            Record::Message { header, data } if channels.contains(&header.channel_id) => match decode(&data) {
                Some(record) => Ok(each(Item::Cycle(&record))),
                None => Ok(each(Item::Damaged {
                    cycle: Some(header.sequence),
                    why: format!("cycle record {} ({} bytes) does not decode", header.sequence, data.len()),
                })),
            },
            _ => Ok(true),
            },
        })
    }
}

/// Reads until `buf` is full or the file ends; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The file from inside its footer record (whose opcode and length were read): whole only if
/// the footer's 20 bytes and the closing MCAP magic are all there.
fn footer_to_the_end(r: &mut impl Read, len: u64) -> std::io::Result<Cut> {
    const FOOTER_BODY: usize = 20;
    if len != FOOTER_BODY as u64 {
        return Ok(Cut::Damaged(format!("its footer claims {len} bytes, not {FOOTER_BODY}")));
    }
    let mut rest = [0u8; FOOTER_BODY + 8];
    if read_full(r, &mut rest)? < rest.len() {
        return Ok(Cut::Truncated("the file ends inside its footer".into()));
    }
    if rest[FOOTER_BODY..] != mcap::MAGIC[..] {
        return Ok(Cut::Damaged("the file does not end with the MCAP magic".into()));
    }
    Ok(Cut::End)
}

/// How reading the cycles ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Cut {
    /// At the file's footer: the file is whole.
    End,
    /// The caller stopped before the end.
    Stopped,
    /// The file ends early (its writer died): how.
    Truncated(String),
    /// The framing is damaged (a record claims more bytes than any holds), so nothing after it
    /// can be found: which.
    Damaged(String),
}

/// What the recording at `path` holds, in file order: `r<seq>` for a cycle record, `k<seq>`
/// for a keyframe, and the reason for an unreadable keyframe.
#[cfg(test)]
pub(crate) fn items_in_order(path: &Path) -> Vec<String> {
    let mut items = Vec::new();
    FlightFile::open(path)
        .unwrap()
        .for_each(|item| {
            items.push(match item {
                Item::Cycle(r) => format!("r{}", r.seq),
                Item::Keyframe(k) => format!("k{}", k.seq),
                Item::UnreadableKeyframe(why) | Item::Damaged { why, .. } => why,
            });
            true
        })
        .unwrap();
    items
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadpipe_shared::Config;

    fn scratch_dir(test: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quadpipe-flight-file-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn texts() -> ConfigTexts {
        ConfigTexts::of(&Config::load_default().unwrap()).unwrap()
    }

    fn record(seq: u64) -> CycleRecord {
        let mut r = CycleRecord { seq, stamp_ns: 10 + seq, now_ns: 5 + seq, ..Default::default() };
        r.pwm.thrust_us = 1400 + seq as u16;
        r.telemetry.position_m = [seq as f64, f64::NAN, -0.0];
        // Some cycles take samples, one more than a record holds.
        let n = (seq % 4) as usize;
        r.counts = [n as u32, (n / 2) as u32, 1, 0];
        for i in 0..n {
            r.poses[i].seq = seq * 10 + i as u64;
        }
        r.servo[0].servos[1].load = -(seq as i16);
        if seq == 7 {
            r.counts[1] = r.rc.len() as u32 + 1;
            r.left_out[1] = 1;
        }
        r
    }

    #[test]
    fn a_written_file_gives_back_its_config_and_every_record_bit_for_bit() {
        let dir = scratch_dir("round-trip");
        let path = dir.join("f.mcap");
        let mut w = FlightWriter::create(&path, &texts()).unwrap();
        let written: Vec<_> = (0..100).map(record).collect();
        for r in &written {
            w.write(r).unwrap();
        }
        w.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let f = FlightFile::open(&path).unwrap();
        assert_eq!(f.config().unwrap(), texts());
        let (held, loaded) = (f.config().unwrap().config().unwrap(), Config::load_default().unwrap());
        assert_eq!(
            (&held.system, &held.profile, &held.profile_name),
            (&loaded.system, &loaded.profile, &loaded.profile_name)
        );
        // Named absolute, so that a replay finds what lies beside them from any directory.
        assert!(held.system_file.is_absolute() && held.profile_file.is_absolute(), "{held:?}");
        let mut read = Vec::new();
        assert_eq!(
            f.for_each_cycle(|r| {
                read.push(*r);
                true
            })
            .unwrap(),
            Cut::End
        );
        assert_eq!(read.len(), written.len());
        assert!(read.iter().zip(&written).all(|(a, b)| bytemuck::bytes_of(a) == bytemuck::bytes_of(b)));

        // Cut where a record ends, before the footer, as when the writer dies between two
        // writes: every record is read, and the file is not taken for whole.
        let mut at = mcap::MAGIC.len();
        while bytes[at] != op::DATA_END {
            at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        }
        let no_footer = dir.join("no-footer.mcap");
        std::fs::write(&no_footer, &bytes[..at]).unwrap();
        let mut n = 0;
        let how = FlightFile::open(&no_footer)
            .unwrap()
            .for_each_cycle(|_| {
                n += 1;
                true
            })
            .unwrap();
        assert!(matches!(how, Cut::Truncated(ref why) if why.contains("footer")), "{how:?}");
        assert_eq!(n, 100);

        // Cut inside the footer, or the closing magic changed: not whole either.
        let count_to_the_end = |bytes: &[u8]| {
            let file = dir.join("footer.mcap");
            std::fs::write(&file, bytes).unwrap();
            FlightFile::open(&file).unwrap().for_each_cycle(|_| true).unwrap()
        };
        for short in [1, 8, 20] {
            let how = count_to_the_end(&bytes[..bytes.len() - short]);
            assert!(matches!(how, Cut::Truncated(ref why) if why.contains("inside its footer")), "{short}: {how:?}");
        }
        let mut other_end = bytes.clone();
        *other_end.last_mut().unwrap() ^= 0xff;
        let how = count_to_the_end(&other_end);
        assert!(matches!(how, Cut::Damaged(ref why) if why.contains("MCAP magic")), "{how:?}");

        // Cut off mid-file, as when the writer dies: the records before the cut are still read.
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let f = FlightFile::open(&cut).unwrap();
        let mut n = 0;
        let how = f
            .for_each_cycle(|_| {
                n += 1;
                true
            })
            .unwrap();
        assert!(matches!(how, Cut::Truncated(_)), "{how:?}");
        assert!(n > 10 && n < 100, "{n}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn every_tenth_cycle_is_viewable_as_json_by_the_mcap_crates_own_reader() {
        let dir = scratch_dir("view");
        let path = dir.join("f.mcap");
        let mut w = FlightWriter::create(&path, &texts()).unwrap();
        for r in (0..35).map(record) {
            w.write(&r).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (mut cycles, mut viewed) = (0, Vec::new());
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == quadpipe_shared::ipc::RECORD.name {
                cycles += 1;
                continue;
            }
            assert_eq!((m.channel.topic.as_str(), m.channel.message_encoding.as_str()), (view::TOPIC, "json"));
            let schema = m.channel.schema.as_ref().expect("a schema");
            assert_eq!((schema.name.as_str(), schema.encoding.as_str()), (view::SCHEMA_NAME, "jsonschema"));
            let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(schema, view::schema());
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(
                (m.log_time, m.publish_time),
                (10 + v["cycle"].as_u64().unwrap(), 5 + v["cycle"].as_u64().unwrap())
            );
            viewed.push((m.sequence, v["cycle"].as_u64().unwrap(), v["pwm_us"]["thrust"].as_u64().unwrap()));
        }
        assert_eq!(cycles, 35);
        assert_eq!(viewed, [(0, 0, 1400), (1, 10, 1410), (2, 20, 1420), (3, 30, 1430)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_record_is_stored_without_its_unused_slots_and_a_damaged_one_is_refused() {
        let mut buf = Vec::new();
        let empty = record(0);
        encode(&empty, &mut buf);
        assert!(buf.len() < std::mem::size_of::<CycleRecord>() / 3, "{}", buf.len());
        for seq in 0..8 {
            let r = record(seq);
            encode(&r, &mut buf);
            assert_eq!(decode(&buf).map(|d| bytemuck::bytes_of(&d).to_vec()), Some(bytemuck::bytes_of(&r).to_vec()));
            assert_eq!(decode(&buf[..buf.len() - 1]), None);
            buf.push(0);
            assert_eq!(decode(&buf), None);
        }
    }

    #[test]
    fn a_damaged_file_ends_the_reading_with_the_reason() {
        let dir = scratch_dir("damaged");
        let magic = mcap::MAGIC.to_vec();
        // Junk (a record claiming more bytes than the file has), a message claiming 2^64 − 1
        // bytes, a message too short for its header, an attachment too short for its CRC (which
        // mcap 0.26's parser would slice out of bounds on).
        let cases = [
            [magic.clone(), vec![7u8; 100]].concat(),
            [magic.clone(), vec![0x05], u64::MAX.to_le_bytes().to_vec(), vec![1, 2, 3]].concat(),
            [magic.clone(), vec![0x05], 3u64.to_le_bytes().to_vec(), vec![1, 2, 3]].concat(),
            [magic.clone(), vec![0x09], 32u64.to_le_bytes().to_vec(), vec![0; 32]].concat(),
        ];
        for (i, bytes) in cases.iter().enumerate() {
            let path = dir.join(format!("{i}.mcap"));
            std::fs::write(&path, bytes).unwrap();
            let f = FlightFile::open(&path).unwrap();
            assert!(f.config().unwrap_err().contains("not a quadpipe flight recording"), "case {i}");
            let how = f.for_each_cycle(|_| panic!("case {i}: no record to read")).unwrap();
            assert!(matches!(how, Cut::Truncated(_) | Cut::Damaged(_)), "case {i}: {how:?}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cycle_records_of_another_layout_are_refused_naming_the_file() {
        let dir = scratch_dir("layout");
        let path = dir.join("other.mcap");
        let mut w = FlightWriter::create(&path, &texts()).unwrap();
        w.write(&record(0)).unwrap();
        w.finish().unwrap();
        // The same file as if written by a build whose record is 8 bytes longer.
        let ours = schema_text();
        let theirs = ours.replace(
            &format!("{} bytes", std::mem::size_of::<CycleRecord>()),
            &format!("{} bytes", std::mem::size_of::<CycleRecord>() + 8),
        );
        assert_eq!(ours.len(), theirs.len());
        let bytes = std::fs::read(&path).unwrap();
        let at = bytes.windows(ours.len()).position(|w| w == ours.as_bytes()).unwrap();
        let mut changed = bytes.clone();
        changed[at..at + ours.len()].copy_from_slice(theirs.as_bytes());
        std::fs::write(&path, &changed).unwrap();
        let err = FlightFile::open(&path).unwrap().for_each_cycle(|_| panic!("decoded a foreign layout")).unwrap_err();
        assert!(err.contains("other.mcap") && err.contains("not laid out"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn keyframes_of_another_layout_are_passed_on_as_unreadable_and_the_records_still_read() {
        let dir = scratch_dir("keyframe-layout");
        let path = dir.join("other.mcap");
        let mut w = FlightWriter::create(&path, &texts()).unwrap();
        w.write(&record(0)).unwrap();
        w.write_keyframe(&Keyframe { seq: 0, len: 1, ..Keyframe::default() }).unwrap();
        w.finish().unwrap();
        assert_eq!(items_in_order(&path), ["r0", "k0"]);
        // The same file as if written by a build whose keyframe head is laid out otherwise.
        let theirs = KEYFRAME_SCHEMA.replace("u64 little-endian hash", "u32 little-endian hash");
        assert_ne!(theirs, KEYFRAME_SCHEMA);
        let bytes = std::fs::read(&path).unwrap();
        let at = bytes.windows(theirs.len()).position(|w| w == KEYFRAME_SCHEMA.as_bytes()).unwrap();
        let mut changed = bytes.clone();
        changed[at..at + theirs.len()].copy_from_slice(theirs.as_bytes());
        std::fs::write(&path, &changed).unwrap();
        let seen = items_in_order(&path);
        assert_eq!(seen[0], "r0");
        assert!(seen[1].contains("its schema is not this build's layout"), "{seen:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_that_is_no_recording_is_refused_by_name() {
        let dir = scratch_dir("bad");
        let path = dir.join("not.mcap");
        std::fs::write(&path, b"hello").unwrap();
        let err = FlightFile::open(&path).err().unwrap();
        assert!(err.contains("not.mcap") && err.contains("not an MCAP file"), "{err}");
        // What a recorder killed before control sent anything leaves.
        let empty = dir.join("empty.mcap");
        std::fs::write(&empty, b"").unwrap();
        let err = FlightFile::open(&empty).err().unwrap();
        assert!(err.contains("empty.mcap: empty: its recorder stopped before control sent anything"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
