//! Reading recordings back: every message in file order, the metadata and the attachments,
//! and the exact deftgrip message from a JSON message's `raw` field.
//!
//! The reader is linear and does not need the summary section, so a file cut off by SIGKILL
//! (no summary, no footer, maybe half a chunk at the end) is read up to its last complete
//! record; where it stopped is reported, not raised. A record outside a chunk whose declared
//! length runs past the end of a file that is not closed (no footer record and closing magic
//! at its end) is where the file was cut, whatever the length: the chunk the writer was
//! filling still has the `mcap` writer's placeholder length, u64::MAX, in a killed
//! recorder's file. Nothing is allocated from such a length.
//!
//! A recording is untrusted input (a file from another machine, a crafted one): every length it
//! declares is checked before anything is allocated from it. A record that lies within the file, or
//! runs past the end of a closed one, is at most [`limits::MAX_RECORD_BYTES`] (the largest chunk
//! the recorder writes) and at most what the file still holds; a record inside a chunk at most what
//! its chunk still holds; a string or a data field at most what its record still holds; a zstd
//! chunk decompresses to at most its declared size, which is itself at most `MAX_RECORD_BYTES` and
//! at most [`limits::ZSTD_MAX_EXPANSION`] times its compressed size, and which a zstd frame's own
//! content size must confirm. The records themselves are parsed here, by the MCAP specification's
//! layout, and not by the `mcap` crate's record parser: that parser reserves a string's declared
//! length before reading it (4 GiB from a 20-byte record) and slices an attachment's CRC without
//! checking that it is there (a panic), and its readers grow their buffer to a record's declared
//! length before reading it (2⁴⁰ bytes: an abort). The `mcap` crate still decompresses zstd chunks,
//! with a record length limit of the chunk's checked size. Anything that breaks a limit is
//! [`ReadError::Malformed`] with the file, the byte offset of the record and the limit.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use shm_types::{FrameHeader, PixelFormat};

use crate::encode::Recordable;
use crate::limits::{self, MAX_RECORD_BYTES, ZSTD_MAX_EXPANSION};

/// Why a recording could not be read or a message decoded.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is no MCAP file at all (not even its start is readable).
    #[error("{path}: not an MCAP recording: {what}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the MCAP reader said.
        what: String,
    },
    /// A record breaks a limit or the MCAP layout: a length longer than a deftgrip recording's
    /// records or than what holds it, a string or a field past its record's end, a chunk
    /// whose contents are not what its header declares, a message on an undeclared channel.
    #[error("{path}: the {record} at byte {offset}: {what}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// Byte offset of the record in the file (of its chunk, for a record inside one).
        offset: u64,
        /// Which record: `metadata record`, `chunk`, `schema record 2 of the chunk`.
        record: String,
        /// What is wrong, with the limit or the size that was expected.
        what: String,
    },
    /// A message is not what its channel's schema says.
    #[error("{topic} message {index}: {what}")]
    Decode {
        /// Its topic.
        topic: String,
        /// Its position in the file, from 0.
        index: u64,
        /// What is wrong.
        what: String,
    },
}

/// One message as read from a file.
#[derive(Debug, Clone)]
pub struct RecordedMessage<'a> {
    /// Its topic.
    pub topic: &'a str,
    /// Its schema name.
    pub schema_name: &'a str,
    /// Receive time (CLOCK_MONOTONIC) in the recorder.
    pub log_time_ns: u64,
    /// The publisher's publish time.
    pub publish_time_ns: u64,
    /// Position in the file, from 0.
    pub index: u64,
    /// The JSON message.
    pub data: &'a [u8],
}

/// What a file held besides its messages, and how far it could be read.
#[derive(Debug, Clone, Default)]
pub struct FileInfo {
    /// The file.
    pub path: PathBuf,
    /// Messages read.
    pub messages: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Schema name and encoding per topic.
    pub schemas: BTreeMap<String, (String, String)>,
    /// Metadata records by name (the last one of each name).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments by name.
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// `true` when the summary section and footer were there (a cleanly closed file).
    pub complete: bool,
    /// Where reading stopped early (a cut-off file), with the reader's reason.
    pub stopped: Option<String>,
}

/// Reads `path` message by message, calling `each` for every message in file order; returns
/// what else the file held. A cut-off end (a record running past the end of a file without
/// its footer, whatever length it declares) stops the reading and is reported in
/// [`FileInfo::stopped`]; a record that breaks a limit within the file is
/// [`ReadError::Malformed`]; an error of `each` stops the reading and is returned.
pub fn read_file<E>(
    path: &Path,
    each: impl FnMut(&RecordedMessage<'_>) -> Result<(), E>,
) -> Result<Result<FileInfo, E>, ReadError> {
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_bytes(path, &bytes, each)
}

/// As [`read_file`], on the bytes of a file already read (`path` names it in errors).
pub fn read_bytes<E>(
    path: &Path,
    bytes: &[u8],
    mut each: impl FnMut(&RecordedMessage<'_>) -> Result<(), E>,
) -> Result<Result<FileInfo, E>, ReadError> {
    if bytes.len() < mcap::MAGIC.len() || &bytes[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
            what: "it does not start with the MCAP magic bytes".into(),
        });
    }
    let mut reader = FileReader {
        path,
        info: FileInfo {
            path: path.to_path_buf(),
            ..FileInfo::default()
        },
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        each: &mut each,
        failed: None,
    };
    let closed = closed(bytes);
    let mut pos = mcap::MAGIC.len();
    loop {
        let rest = bytes.len() - pos;
        if rest == 0 {
            reader.info.stopped = Some(format!(
                "the file ends at byte {pos} after a complete record, without a footer"
            ));
            break;
        }
        if rest < OPCODE_LEN {
            reader.info.stopped = Some(format!(
                "cut off at byte {pos}: {rest} byte(s) of a record's opcode and length"
            ));
            break;
        }
        let opcode = bytes[pos];
        let len = u64::from_le_bytes(
            bytes[pos + 1..pos + OPCODE_LEN]
                .try_into()
                .unwrap_or([0; 8]),
        );
        let held = rest - OPCODE_LEN;
        // Past the end of a file its writer did not close: the file was cut in this record,
        // whatever it declares (a killed recorder's last chunk declares u64::MAX).
        if len > held as u64 && !closed {
            reader.info.stopped = Some(format!(
                "cut off in the {} at byte {pos}: it declares {len} bytes, the file holds {held} more",
                record_name(opcode),
            ));
            break;
        }
        if len > MAX_RECORD_BYTES {
            return Err(reader.malformed(
                pos,
                record_name(opcode).into(),
                format!(
                    "it declares {len} bytes; a deftgrip recording's records are at most {MAX_RECORD_BYTES} bytes (a chunk of {} bytes closed by a {}×{} frame in base64 JSON)",
                    limits::MAX_CHUNK_TARGET_BYTES,
                    limits::MAX_FRAME_SIDE_PX,
                    limits::MAX_FRAME_PIXELS / u64::from(limits::MAX_FRAME_SIDE_PX),
                ),
            ));
        }
        if len > held as u64 {
            return Err(reader.malformed(
                pos,
                record_name(opcode).into(),
                format!(
                    "it declares {len} bytes, the file holds {held} more; the file ends in its footer and magic, so it was not cut off"
                ),
            ));
        }
        let len = len as usize;
        let body = &bytes[pos + OPCODE_LEN..pos + OPCODE_LEN + len];
        match opcode {
            op::CHUNK => reader.chunk(pos, &bytes[pos..pos + OPCODE_LEN + len], body)?,
            op::FOOTER => {
                let after = &bytes[pos + OPCODE_LEN + len..];
                if after == mcap::MAGIC {
                    reader.info.complete = true;
                } else {
                    reader.info.stopped = Some(format!(
                        "the {} byte(s) after the footer at byte {pos} are not the closing magic",
                        after.len()
                    ));
                }
                break;
            }
            _ => reader.record(opcode, body, pos, None)?,
        }
        if let Some(e) = reader.failed.take() {
            return Ok(Err(e));
        }
        pos += OPCODE_LEN + len;
    }
    Ok(Ok(reader.info))
}

/// An MCAP record's opcode and length: 1 + 8 bytes.
const OPCODE_LEN: usize = 1 + 8;

/// A footer record's body: summary start, summary offset start, summary CRC.
const FOOTER_LEN: usize = 8 + 8 + 4;

/// Whether `bytes` end as a writer closes a file: a footer record (MCAP specification,
/// "Footer") whose summary offsets are zero or before it, then the magic. A killed writer
/// leaves neither, so a record of a closed file that runs past its end lies about its length
/// rather than marking a cut.
fn closed(bytes: &[u8]) -> bool {
    let magic = mcap::MAGIC.len();
    let Some(at) = bytes.len().checked_sub(OPCODE_LEN + FOOTER_LEN + magic) else {
        return false;
    };
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap_or([0xFF; 8]));
    let before = |offset: u64| offset == 0 || (magic as u64..at as u64).contains(&offset);
    at >= magic
        && bytes[at] == op::FOOTER
        && u64_at(at + 1) == FOOTER_LEN as u64
        && before(u64_at(at + OPCODE_LEN))
        && before(u64_at(at + OPCODE_LEN + 8))
        && &bytes[at + OPCODE_LEN + FOOTER_LEN..] == mcap::MAGIC
}

/// The record's name for messages, by its MCAP opcode.
fn record_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header record",
        op::FOOTER => "footer record",
        op::SCHEMA => "schema record",
        op::CHANNEL => "channel record",
        op::MESSAGE => "message record",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index record",
        op::CHUNK_INDEX => "chunk index record",
        op::ATTACHMENT => "attachment record",
        op::ATTACHMENT_INDEX => "attachment index record",
        op::STATISTICS => "statistics record",
        op::METADATA => "metadata record",
        op::METADATA_INDEX => "metadata index record",
        op::SUMMARY_OFFSET => "summary offset record",
        op::DATA_END => "data end record",
        _ => "record of unknown opcode",
    }
}

/// A record's body, read field by field; every length is checked against what is left.
struct Fields<'b> {
    bytes: &'b [u8],
    pos: usize,
}

impl<'b> Fields<'b> {
    fn new(bytes: &'b [u8]) -> Self {
        Fields { bytes, pos: 0 }
    }

    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, n: u64, field: &str) -> Result<&'b [u8], String> {
        if n > self.left() as u64 {
            return Err(format!(
                "its {field} declares {n} bytes at byte {} of the record; the record has {} left",
                self.pos,
                self.left()
            ));
        }
        let out = &self.bytes[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        if self.left() < N {
            return Err(format!(
                "it ends before its {field} ({N} bytes at byte {} of a {}-byte record)",
                self.pos,
                self.bytes.len()
            ));
        }
        let mut out = [0u8; N];
        out.copy_from_slice(&self.bytes[self.pos..self.pos + N]);
        self.pos += N;
        Ok(out)
    }

    fn u16(&mut self, field: &str) -> Result<u16, String> {
        self.array(field).map(u16::from_le_bytes)
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        self.array(field).map(u32::from_le_bytes)
    }

    fn u64(&mut self, field: &str) -> Result<u64, String> {
        self.array(field).map(u64::from_le_bytes)
    }

    /// A string: u32 length, UTF-8 bytes.
    fn string(&mut self, field: &str) -> Result<&'b str, String> {
        let len = self.u32(field)?;
        let bytes = self.take(u64::from(len), field)?;
        std::str::from_utf8(bytes).map_err(|e| format!("its {field} is not UTF-8: {e}"))
    }

    /// A map of strings: u32 byte length, then key and value strings filling it exactly.
    fn string_map(&mut self, field: &str) -> Result<BTreeMap<String, String>, String> {
        let len = self.u32(field)?;
        let mut map = Fields::new(self.take(u64::from(len), field)?);
        let mut out = BTreeMap::new();
        while map.left() > 0 {
            let k = map.string(field)?;
            let v = map.string(field)?;
            if out.insert(k.to_string(), v.to_string()).is_some() {
                return Err(format!("its {field} has the key {k:?} twice"));
            }
        }
        Ok(out)
    }

    fn rest(&mut self) -> &'b [u8] {
        let out = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        out
    }
}

/// A schema as its record declared it.
struct SchemaInfo {
    name: String,
    encoding: String,
}

/// A channel as its record declared it.
struct ChannelInfo {
    topic: String,
    schema_id: u16,
}

/// The state of one file's read: the schemas and channels declared so far, what the file
/// held, and the caller's message handler.
struct FileReader<'p, 'f, E, F: FnMut(&RecordedMessage<'_>) -> Result<(), E>> {
    path: &'p Path,
    info: FileInfo,
    schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
    each: &'f mut F,
    /// The handler's error, which ends the read.
    failed: Option<E>,
}

impl<E, F: FnMut(&RecordedMessage<'_>) -> Result<(), E>> FileReader<'_, '_, E, F> {
    fn malformed(&self, offset: usize, record: String, what: String) -> ReadError {
        ReadError::Malformed {
            path: self.path.to_path_buf(),
            offset: offset as u64,
            record,
            what,
        }
    }

    /// One record outside a chunk (`inner` is `None`) or the `inner`-th record of the chunk
    /// at `offset`.
    fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        offset: usize,
        inner: Option<usize>,
    ) -> Result<(), ReadError> {
        let name = || match inner {
            None => record_name(opcode).to_string(),
            Some(i) => format!("{} {i} of the chunk", record_name(opcode)),
        };
        self.parse(opcode, body)
            .map_err(|what| self.malformed(offset, name(), what))
    }

    fn parse(&mut self, opcode: u8, body: &[u8]) -> Result<(), String> {
        let mut f = Fields::new(body);
        match opcode {
            op::SCHEMA => {
                let id = f.u16("id")?;
                let name = f.string("name")?;
                let encoding = f.string("encoding")?;
                let len = f.u32("data length")?;
                f.take(u64::from(len), "data")?;
                if id != 0 {
                    self.schemas.insert(
                        id,
                        SchemaInfo {
                            name: name.to_string(),
                            encoding: encoding.to_string(),
                        },
                    );
                }
            }
            op::CHANNEL => {
                let id = f.u16("id")?;
                let schema_id = f.u16("schema id")?;
                let topic = f.string("topic")?;
                f.string("message encoding")?;
                f.string_map("metadata")?;
                if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
                    return Err(format!(
                        "channel {id} ({topic}) names schema {schema_id}, which no schema record declared before it"
                    ));
                }
                self.channels.insert(
                    id,
                    ChannelInfo {
                        topic: topic.to_string(),
                        schema_id,
                    },
                );
            }
            op::MESSAGE => {
                let channel_id = f.u16("channel id")?;
                f.u32("sequence")?;
                let log_time_ns = f.u64("log time")?;
                let publish_time_ns = f.u64("publish time")?;
                let data = f.rest();
                self.message(channel_id, log_time_ns, publish_time_ns, data)?;
            }
            op::METADATA => {
                let name = f.string("name")?;
                let map = f.string_map("metadata")?;
                self.info.metadata.insert(name.to_string(), map);
            }
            op::ATTACHMENT => {
                f.u64("log time")?;
                f.u64("create time")?;
                let name = f.string("name")?;
                f.string("media type")?;
                let len = f.u64("data length")?;
                let data = f.take(len, "data")?;
                let covered = f.pos;
                let crc = f.u32("CRC")?;
                if crc != 0 && crc != crc32(&body[..covered]) {
                    return Err(format!(
                        "its CRC {crc:#010x} is not the CRC of its contents, {:#010x}",
                        crc32(&body[..covered])
                    ));
                }
                self.info
                    .attachments
                    .insert(name.to_string(), data.to_vec());
            }
            op::HEADER => {
                f.string("profile")?;
                f.string("library")?;
            }
            // Indexes, statistics and the data end: a linear reader needs none of them.
            _ => {}
        }
        Ok(())
    }

    fn message(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), String> {
        let Some(channel) = self.channels.get(&channel_id) else {
            return Err(format!(
                "a message on channel {channel_id}, which no channel record declared before it"
            ));
        };
        let (schema_name, schema_encoding) = self
            .schemas
            .get(&channel.schema_id)
            .map_or(("", ""), |s| (s.name.as_str(), s.encoding.as_str()));
        let topic = channel.topic.as_str();
        if !self.info.schemas.contains_key(topic) {
            self.info.schemas.insert(
                topic.to_string(),
                (schema_name.to_string(), schema_encoding.to_string()),
            );
        }
        match self.info.per_topic.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                self.info.per_topic.insert(topic.to_string(), 1);
            }
        }
        let recorded = RecordedMessage {
            topic,
            schema_name,
            log_time_ns,
            publish_time_ns,
            index: self.info.messages,
            data,
        };
        self.info.messages += 1;
        if self.failed.is_none()
            && let Err(e) = (self.each)(&recorded)
        {
            self.failed = Some(e);
        }
        Ok(())
    }

    /// The chunk at `offset`: `whole` is its record (opcode and length included), `body` the
    /// record's body. Its header is checked against the limits before anything is
    /// decompressed; its records are then read one by one.
    fn chunk(&mut self, offset: usize, whole: &[u8], body: &[u8]) -> Result<(), ReadError> {
        let header = ChunkHeader::parse(body)
            .map_err(|what| self.malformed(offset, "chunk".into(), what))?;
        match header.compression {
            "" => {
                let mut records = Fields::new(header.records);
                let mut i = 0;
                while records.left() > 0 {
                    let opcode = records
                        .array::<1>("opcode")
                        .map_err(|what| self.malformed(offset, "chunk".into(), what))?[0];
                    let (len, record) = records
                        .u64("record length")
                        .and_then(|len| Ok((len, records.take(len, "record")?)))
                        .map_err(|what| {
                            self.malformed(offset, format!("record {i} of the chunk"), what)
                        })?;
                    debug_assert_eq!(len as usize, record.len());
                    self.record(opcode, record, offset, Some(i))?;
                    if self.failed.is_some() {
                        return Ok(());
                    }
                    i += 1;
                }
                if header.crc != 0 && header.crc != crc32(header.records) {
                    return Err(self.malformed(
                        offset,
                        "chunk".into(),
                        format!(
                            "its CRC {:#010x} is not the CRC of its records, {:#010x}",
                            header.crc,
                            crc32(header.records)
                        ),
                    ));
                }
                Ok(())
            }
            "zstd" => self.zstd_chunk(offset, whole, &header),
            other => Err(self.malformed(
                offset,
                "chunk".into(),
                format!("its compression is {other:?}; a deftgrip recording's chunks are zstd or uncompressed"),
            )),
        }
    }

    /// A zstd chunk, decompressed by the `mcap` crate's sans-io reader with a record length
    /// limit of the chunk's declared (and checked) size: no record inside it can make the
    /// reader reserve more. The chunk is one zstd frame, as the recorder writes it; when the
    /// frame declares its content size, that size must be the chunk's.
    fn zstd_chunk(
        &mut self,
        offset: usize,
        whole: &[u8],
        header: &ChunkHeader<'_>,
    ) -> Result<(), ReadError> {
        if header.records.is_empty() && header.uncompressed_size == 0 {
            return Ok(());
        }
        let path = self.path;
        let err = |what: String| ReadError::Malformed {
            path: path.to_path_buf(),
            offset: offset as u64,
            record: "chunk".into(),
            what,
        };
        if let Some(declared) = zstd_content_size(header.records).map_err(&err)?
            && declared != header.uncompressed_size
        {
            return Err(err(format!(
                "its zstd frame declares {declared} bytes of content; the chunk header declares {}",
                header.uncompressed_size
            )));
        }
        let limit = header.uncompressed_size.max(1) as usize;
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_validate_chunk_crcs(true)
                .with_record_length_limit(limit.max(whole.len())),
        );
        let mut rest = whole;
        let mut i = 0;
        let mut regenerated = 0u64;
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    regenerated += (OPCODE_LEN + data.len()) as u64;
                    if regenerated > header.uncompressed_size {
                        return Err(err(format!(
                            "its records run past its declared {} uncompressed bytes",
                            header.uncompressed_size
                        )));
                    }
                    self.record(opcode, data, offset, Some(i))?;
                    if self.failed.is_some() {
                        return Ok(());
                    }
                    i += 1;
                }
                Err(e) => {
                    return Err(err(format!(
                        "its zstd records do not decompress to the {} bytes its header declares: {e}",
                        header.uncompressed_size
                    )));
                }
            }
        }
        if regenerated != header.uncompressed_size {
            return Err(err(format!(
                "its records hold {regenerated} bytes; its header declares {}",
                header.uncompressed_size
            )));
        }
        Ok(())
    }
}

/// A chunk's header (MCAP specification, "Chunk"), checked: its compressed records within the
/// record, its uncompressed size within [`MAX_RECORD_BYTES`] and, for zstd, within
/// [`ZSTD_MAX_EXPANSION`] times the compressed size; uncompressed records exactly as long as
/// declared.
struct ChunkHeader<'b> {
    uncompressed_size: u64,
    crc: u32,
    compression: &'b str,
    records: &'b [u8],
}

impl<'b> ChunkHeader<'b> {
    fn parse(body: &'b [u8]) -> Result<Self, String> {
        let mut f = Fields::new(body);
        f.u64("message start time")?;
        f.u64("message end time")?;
        let uncompressed_size = f.u64("uncompressed size")?;
        let crc = f.u32("uncompressed CRC")?;
        let compression = f.string("compression")?;
        let compressed_size = f.u64("compressed size")?;
        let records = f.take(compressed_size, "records")?;
        if uncompressed_size > MAX_RECORD_BYTES {
            return Err(format!(
                "it declares {uncompressed_size} uncompressed bytes; a deftgrip recording's chunks hold at most {MAX_RECORD_BYTES}"
            ));
        }
        match compression {
            "" if uncompressed_size != compressed_size => Err(format!(
                "it is uncompressed but declares {uncompressed_size} uncompressed bytes for {compressed_size} bytes of records"
            )),
            "zstd" if uncompressed_size > compressed_size.saturating_mul(ZSTD_MAX_EXPANSION) => {
                Err(format!(
                    "it declares {uncompressed_size} uncompressed bytes from {compressed_size} zstd bytes: more than zstd regenerates ({ZSTD_MAX_EXPANSION} bytes per byte at most)"
                ))
            }
            _ => Ok(ChunkHeader {
                uncompressed_size,
                crc,
                compression,
                records,
            }),
        }
    }
}

/// The content size a zstd frame's header declares (RFC 8878 §3.1.1.1), `None` when the
/// frame does not declare one (a streamed frame). Refuses data that is no zstd frame.
fn zstd_content_size(frame: &[u8]) -> Result<Option<u64>, String> {
    const MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];
    if frame.len() < 5 || frame[..4] != MAGIC {
        return Err("its records do not start with a zstd frame (magic 28 B5 2F FD)".into());
    }
    let descriptor = frame[4];
    let single_segment = descriptor & 0x20 != 0;
    let fcs_bytes = match descriptor >> 6 {
        0 if single_segment => 1,
        0 => 0,
        1 => 2,
        2 => 4,
        _ => 8,
    };
    let dict_bytes = [0, 1, 2, 4][usize::from(descriptor & 0x03)];
    let at = 5 + usize::from(!single_segment) + dict_bytes;
    if fcs_bytes == 0 {
        return Ok(None);
    }
    let Some(field) = frame.get(at..at + fcs_bytes) else {
        return Err("its zstd frame header is cut short".into());
    };
    let mut le = [0u8; 8];
    le[..fcs_bytes].copy_from_slice(field);
    let size = u64::from_le_bytes(le);
    // A 2-byte field counts from 256 (RFC 8878 §3.1.1.1.4).
    Ok(Some(if fcs_bytes == 2 { size + 256 } else { size }))
}

/// CRC-32 (ISO-HDLC, as MCAP's CRCs), bit by bit through a table built at compile time.
fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| {
        TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8)
    })
}

/// The recordings in `inputs`: files as given, folders as every `*.mcap` in them, by name.
pub fn expand(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, ReadError> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|source| ReadError::Io {
                    path: p.clone(),
                    source,
                })?
                .flatten()
                .map(|e| e.path())
                .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
                .collect();
            found.sort();
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    Ok(files)
}

/// The fields of a deftgrip JSON message a reader needs; every other field is skipped without
/// being built (a `serde_json::Value` of a crafted message would take 32 bytes per 2 bytes of
/// JSON: `[0,0,…]`).
#[derive(serde::Deserialize)]
struct Raw<'a> {
    #[serde(borrow)]
    raw: Option<Cow<'a, str>>,
}

/// The fields of a frame message a reader needs.
#[derive(serde::Deserialize)]
struct FrameFields<'a> {
    #[serde(borrow)]
    header_raw: Option<Cow<'a, str>>,
    #[serde(borrow)]
    data: Option<Cow<'a, str>>,
    #[serde(borrow)]
    format: Option<Cow<'a, str>>,
}

fn decode_err(m: &RecordedMessage<'_>, what: String) -> ReadError {
    ReadError::Decode {
        topic: m.topic.to_string(),
        index: m.index,
        what,
    }
}

fn field<'v>(
    v: &'v Option<Cow<'_, str>>,
    key: &str,
    m: &RecordedMessage<'_>,
) -> Result<&'v str, ReadError> {
    v.as_deref().ok_or_else(|| {
        decode_err(
            m,
            format!("no \"{key}\" string field (a deftgrip recording has one)"),
        )
    })
}

fn decode_base64(s: &str, m: &RecordedMessage<'_>, key: &str) -> Result<Vec<u8>, ReadError> {
    BASE64
        .decode(s)
        .map_err(|e| decode_err(m, format!("\"{key}\" is not base64: {e}")))
}

fn parse_json<'a, T: serde::Deserialize<'a>>(m: &RecordedMessage<'a>) -> Result<T, ReadError> {
    serde_json::from_slice(m.data).map_err(|e| decode_err(m, format!("not JSON: {e}")))
}

/// The deftgrip message `T` of a recorded JSON message, bit for bit, from its `raw` field.
pub fn decode<T: Recordable>(m: &RecordedMessage<'_>) -> Result<T, ReadError> {
    if m.schema_name != T::TYPE_NAME {
        return Err(decode_err(
            m,
            format!("schema is \"{}\", not {}", m.schema_name, T::TYPE_NAME),
        ));
    }
    let v: Raw<'_> = parse_json(m)?;
    let encoded = field(&v.raw, "raw", m)?;
    if encoded.len() != base64::encoded_len(size_of::<T>(), true).unwrap_or(0) {
        return Err(decode_err(
            m,
            format!(
                "\"raw\" has {} base64 characters; a {} of {} bytes has {}",
                encoded.len(),
                T::TYPE_NAME,
                size_of::<T>(),
                base64::encoded_len(size_of::<T>(), true).unwrap_or(0)
            ),
        ));
    }
    let raw = decode_base64(encoded, m, "raw")?;
    if raw.len() != size_of::<T>() {
        return Err(decode_err(
            m,
            format!(
                "\"raw\" has {} bytes; a {} has {}",
                raw.len(),
                T::TYPE_NAME,
                size_of::<T>()
            ),
        ));
    }
    Ok(bytemuck::pod_read_unaligned(&raw))
}

/// The frame header and pixels of a recorded camera message, as they crossed shared memory:
/// a `foxglove.RawImage` (the pixels as stored) or a `foxglove.CompressedImage` (PNG or JPEG,
/// decoded by [`decompress_frame`] and laid out with the recorded header's stride). A PNG
/// frame comes back bit for bit; a JPEG one with JPEG's losses.
///
/// The header is checked against the camera's limits ([`limits::check_frame_header`]) and
/// the data's length against the header before any pixel buffer is made.
pub fn decode_frame(m: &RecordedMessage<'_>) -> Result<(FrameHeader, Vec<u8>), ReadError> {
    let compressed = match m.schema_name {
        crate::encode::RAW_IMAGE => false,
        crate::encode::COMPRESSED_IMAGE => true,
        other => {
            return Err(decode_err(
                m,
                format!(
                    "schema is \"{other}\", not {} or {}",
                    crate::encode::RAW_IMAGE,
                    crate::encode::COMPRESSED_IMAGE
                ),
            ));
        }
    };
    let v: FrameFields<'_> = parse_json(m)?;
    let header_b64 = field(&v.header_raw, "header_raw", m)?;
    if header_b64.len() != base64::encoded_len(size_of::<FrameHeader>(), true).unwrap_or(0) {
        return Err(decode_err(
            m,
            format!(
                "\"header_raw\" has {} base64 characters; a FrameHeader of {} bytes has {}",
                header_b64.len(),
                size_of::<FrameHeader>(),
                base64::encoded_len(size_of::<FrameHeader>(), true).unwrap_or(0)
            ),
        ));
    }
    let raw = decode_base64(header_b64, m, "header_raw")?;
    if raw.len() != size_of::<FrameHeader>() {
        return Err(decode_err(
            m,
            format!(
                "\"header_raw\" has {} bytes; a FrameHeader has {}",
                raw.len(),
                size_of::<FrameHeader>()
            ),
        ));
    }
    let header: FrameHeader = bytemuck::pod_read_unaligned(&raw);
    let layout = limits::check_frame_header(&header)
        .map_err(|e| decode_err(m, format!("frame {}: {e}", header.frame_index)))?;
    let data_b64 = field(&v.data, "data", m)?;
    let pixels = if compressed {
        let format = field(&v.format, "format", m)?;
        let data = decode_base64(data_b64, m, "data")?;
        decompress_frame(&header, format, &data).map_err(|e| decode_err(m, e.to_string()))?
    } else {
        // Raw pixels: exactly stride × height of them, checked on the base64 length first.
        let want = base64::encoded_len(layout.bytes, true).unwrap_or(0);
        if data_b64.len() != want {
            return Err(decode_err(
                m,
                format!(
                    "{} base64 characters of pixels; stride {} × height {} is {} bytes, {want} characters",
                    data_b64.len(),
                    header.stride_bytes,
                    header.height_px,
                    layout.bytes
                ),
            ));
        }
        decode_base64(data_b64, m, "data")?
    };
    if pixels.len() != layout.bytes {
        return Err(decode_err(
            m,
            format!(
                "{} bytes of pixels; stride {} × height {} is {}",
                pixels.len(),
                header.stride_bytes,
                header.height_px,
                layout.bytes
            ),
        ));
    }
    Ok((header, pixels))
}

/// Why a compressed frame could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum FrameDecodeError {
    /// The message names a format deftgrip does not write.
    #[error("format \"{0}\" is not png or jpeg")]
    Format(String),
    /// The header's pixel format is none deftgrip knows.
    #[error("pixel format code {0} is not bgr8, rgb8 or mono8")]
    PixelFormat(u32),
    /// The frame header is outside the camera's limits.
    #[error("{0}")]
    Limits(#[from] limits::FrameHeaderError),
    /// The data is no PNG or JPEG file, or its own header is cut short or not 8-bit.
    #[error("{format} data of {len} bytes: {what}")]
    Header {
        /// `png` or `jpeg`.
        format: String,
        /// Bytes of data.
        len: usize,
        /// What is wrong with its header.
        what: String,
    },
    /// OpenCV could not decode the data.
    #[error("{format} data of {len} bytes does not decode: {what}")]
    Codec {
        /// `png` or `jpeg`.
        format: String,
        /// Bytes of data.
        len: usize,
        /// OpenCV's message.
        what: String,
    },
    /// The image (as its own header declares it, or as decoded) is not the one the frame
    /// header describes.
    #[error(
        "the {format} image is {width}×{height} with {channels} channel(s); the frame header says {want_width}×{want_height} {pixel_format}"
    )]
    Mismatch {
        /// `png` or `jpeg`.
        format: String,
        /// Decoded width.
        width: i32,
        /// Decoded height.
        height: i32,
        /// Decoded channels.
        channels: i32,
        /// Header width.
        want_width: u32,
        /// Header height.
        want_height: u32,
        /// Header pixel format name.
        pixel_format: &'static str,
    },
}

/// What a PNG's or a JPEG's own header declares: width, height, channels, bits per sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ImageInfo {
    width: u32,
    height: u32,
    channels: u32,
    bits: u32,
}

/// The IHDR of a PNG (PNG specification §11.2.2: the signature, then the 13-byte IHDR chunk).
fn png_info(data: &[u8]) -> Result<ImageInfo, String> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    if data.len() < 8 + 8 + 13 || data[..8] != SIGNATURE || &data[12..16] != b"IHDR" {
        return Err("not a PNG file (no signature and IHDR chunk in its first 29 bytes)".into());
    }
    let be = |i: usize| u32::from_be_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
    let channels = match data[25] {
        0 => 1,
        2 | 3 => 3,
        4 => 2,
        6 => 4,
        other => {
            return Err(format!(
                "PNG colour type {other} is none the PNG specification defines"
            ));
        }
    };
    Ok(ImageInfo {
        width: be(16),
        height: be(20),
        channels,
        bits: u32::from(data[24]),
    })
}

/// The frame header (SOFn segment) of a JPEG (ITU T.81 §B.2.2), found by walking its marker
/// segments from SOI.
fn jpeg_info(data: &[u8]) -> Result<ImageInfo, String> {
    if data.len() < 4 || data[..2] != [0xFF, 0xD8] {
        return Err("not a JPEG file (no SOI marker FF D8)".into());
    }
    let mut i = 2;
    loop {
        // Fill bytes (FF FF …) may precede a marker.
        while i < data.len() && data[i] == 0xFF && data.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        let (Some(&0xFF), Some(&marker)) = (data.get(i), data.get(i + 1)) else {
            return Err(format!("no frame header (SOF) segment before byte {i}"));
        };
        i += 2;
        if marker == 0x01 || (0xD0..=0xD7).contains(&marker) {
            continue;
        }
        let Some(len) = data
            .get(i..i + 2)
            .map(|b| usize::from(u16::from_be_bytes([b[0], b[1]])))
        else {
            return Err(format!("a segment length is cut short at byte {i}"));
        };
        let sof = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if sof {
            let Some(s) = data.get(i + 2..i + 8) else {
                return Err(format!("the frame header at byte {i} is cut short"));
            };
            return Ok(ImageInfo {
                bits: u32::from(s[0]),
                height: u32::from(u16::from_be_bytes([s[1], s[2]])),
                width: u32::from(u16::from_be_bytes([s[3], s[4]])),
                channels: u32::from(s[5]),
            });
        }
        if marker == 0xD9 || marker == 0xDA || len < 2 {
            return Err(format!("no frame header (SOF) segment before byte {i}"));
        }
        i += len;
    }
}

/// The width and height a PNG's IHDR or a JPEG's SOF declares, read before anything decodes
/// the image; `None` for data that is neither (no PNG signature, no JPEG SOI marker).
pub fn declared_image_size(data: &[u8]) -> Option<Result<(u32, u32), String>> {
    let info = if data.starts_with(&[0x89, b'P', b'N', b'G']) {
        png_info(data)
    } else if data.starts_with(&[0xFF, 0xD8]) {
        jpeg_info(data)
    } else {
        return None;
    };
    Some(info.map(|i| (i.width, i.height)))
}

/// Decodes the PNG or JPEG `data` of a compressed frame (OpenCV's `imdecode`) into the pixels
/// `header` describes: its pixel format (an rgb8 frame swapped back from OpenCV's BGR) and its
/// stride (row padding zero), `stride_bytes × height_px` bytes.
///
/// Before OpenCV sees the data, the frame header is checked against the camera's limits and
/// the image's own header (PNG IHDR, JPEG SOF) must declare the frame header's size, its
/// channels and 8 bits per sample: a decoder never allocates for a size the frame does not
/// have (a PNG declaring 70000×70000 would make OpenCV reserve 14.7 GB).
pub fn decompress_frame(
    header: &FrameHeader,
    format: &str,
    data: &[u8],
) -> Result<Vec<u8>, FrameDecodeError> {
    use opencv::core::Mat;
    use opencv::prelude::*;
    let declared = match format {
        "png" => png_info(data),
        "jpeg" => jpeg_info(data),
        other => return Err(FrameDecodeError::Format(other.to_string())),
    };
    let pixel_format = PixelFormat::try_from(header.pixel_format)
        .map_err(|_| FrameDecodeError::PixelFormat(header.pixel_format))?;
    let layout = limits::check_frame_header(header)?;
    let declared = declared.map_err(|what| FrameDecodeError::Header {
        format: format.to_string(),
        len: data.len(),
        what,
    })?;
    let bpp = pixel_format.bytes_per_pixel();
    let mismatch = |width: i32, height: i32, channels: i32| FrameDecodeError::Mismatch {
        format: format.to_string(),
        width,
        height,
        channels,
        want_width: header.width_px,
        want_height: header.height_px,
        pixel_format: crate::encode::image_encoding(header.pixel_format),
    };
    if declared.width != header.width_px
        || declared.height != header.height_px
        || declared.channels != bpp
    {
        return Err(mismatch(
            i32::try_from(declared.width).unwrap_or(i32::MAX),
            i32::try_from(declared.height).unwrap_or(i32::MAX),
            declared.channels as i32,
        ));
    }
    if declared.bits != 8 {
        return Err(FrameDecodeError::Header {
            format: format.to_string(),
            len: data.len(),
            what: format!("{} bits per sample; a frame has 8", declared.bits),
        });
    }
    let codec_err = |e: opencv::Error| FrameDecodeError::Codec {
        format: format.to_string(),
        len: data.len(),
        what: e.message,
    };
    let buf = Mat::from_slice(data).map_err(codec_err)?;
    let image = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_UNCHANGED)
        .map_err(codec_err)?;
    let (w, h) = (header.width_px as usize, header.height_px as usize);
    if image.empty()
        || image.cols() as usize != w
        || image.rows() as usize != h
        || image.channels() as u32 != bpp
        || image.depth() != opencv::core::CV_8U
    {
        return Err(mismatch(image.cols(), image.rows(), image.channels()));
    }
    let decoded = image.data_bytes().map_err(codec_err)?;
    let row = layout.row_bytes();
    let stride = layout.stride_bytes as usize;
    let mut pixels = vec![0u8; layout.bytes];
    for (dst, src) in pixels
        .chunks_exact_mut(stride)
        .zip(decoded.chunks_exact(row))
    {
        dst[..row].copy_from_slice(src);
        if pixel_format == PixelFormat::Rgb8 {
            for px in dst[..row].chunks_exact_mut(3) {
                px.swap(0, 2);
            }
        }
    }
    Ok(pixels)
}
