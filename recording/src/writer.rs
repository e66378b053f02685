//! The MCAP files of one recording session: chunked writing, periodic flushes, rotation by
//! size and duration, and a clean close.
//!
//! Files are `<dir>/<name>-<NNN>.mcap`, numbered from the first index not taken (a restarted
//! recorder continues the numbering instead of overwriting). Each file is self-contained: it
//! has every schema and channel, the graph file as the attachment `graph.toml`, the session's
//! `deftgrip.recording` metadata when it opens and `deftgrip.recorder.stats` when it closes.
//!
//! Messages go into chunks of about `chunk_bytes`; a chunk is complete in the file as soon as
//! it is finished, so a file cut off by SIGKILL can be read up to its last complete chunk.
//! [`Recording::flush`] finishes the open chunk, so at most one flush period is lost.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::stats::SessionStats;

/// Why writing failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The MCAP library refused a record.
    #[error("{path}: {what}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being written.
        what: String,
        /// The library's error.
        source: mcap::McapError,
    },
    /// The file could not be created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A channel the session writes: topic, schema name, schema.
#[derive(Debug, Clone)]
pub struct ChannelDef {
    /// MCAP topic (the deftgrip topic name, `tactile/sample`).
    pub topic: String,
    /// Schema name (`deftgrip.TactileSample.v1`, `foxglove.RawImage`).
    pub schema_name: String,
    /// JSON schema.
    pub schema: Vec<u8>,
}

/// How a session writes.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Folder of the files.
    pub dir: PathBuf,
    /// File name before `-NNN.mcap`.
    pub name: String,
    /// Target uncompressed chunk size, bytes.
    pub chunk_bytes: u64,
    /// zstd chunks (else uncompressed).
    pub zstd: bool,
    /// A new file once this many bytes are written, 0 for no limit.
    pub max_bytes: u64,
    /// A new file once this much time passed since it was opened, 0 for no limit.
    pub max_duration_ns: u64,
}

/// Counts the bytes that reach the file.
#[derive(Debug)]
struct Counting<W> {
    inner: W,
    pos: u64,
    end: u64,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.end = self.end.max(self.pos);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counting<W> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        self.end = self.end.max(self.pos);
        Ok(self.pos)
    }
}

type McapWriter = mcap::Writer<Counting<BufWriter<File>>>;

struct OpenFile {
    writer: McapWriter,
    path: PathBuf,
    opened_ns: u64,
    channel_ids: Vec<u16>,
    messages: u64,
}

/// One recording session: the open file and the ones closed before it.
pub struct Recording {
    options: WriterOptions,
    channels: Vec<ChannelDef>,
    session: BTreeMap<String, String>,
    graph_text: Vec<u8>,
    file: Option<OpenFile>,
    /// Paths of every file of this session, in order.
    pub paths: Vec<PathBuf>,
}

impl core::fmt::Debug for Recording {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recording")
            .field("options", &self.options)
            .field("paths", &self.paths)
            .finish_non_exhaustive()
    }
}

fn mcap_err(path: &Path, what: &str) -> impl FnOnce(mcap::McapError) -> WriteError {
    let path = path.to_path_buf();
    let what = what.to_string();
    move |source| WriteError::Mcap { path, what, source }
}

impl Recording {
    /// A session writing `channels`, with `session` metadata and the graph file's text in each
    /// file. No file is opened before [`Recording::open`].
    pub fn new(
        options: WriterOptions,
        channels: Vec<ChannelDef>,
        session: BTreeMap<String, String>,
        graph_text: Vec<u8>,
    ) -> Self {
        Recording {
            options,
            channels,
            session,
            graph_text,
            file: None,
            paths: Vec::new(),
        }
    }

    /// Opens the next file at `now_ns`.
    pub fn open(&mut self, now_ns: u64) -> Result<&Path, WriteError> {
        std::fs::create_dir_all(&self.options.dir).map_err(|source| WriteError::Io {
            path: self.options.dir.clone(),
            source,
        })?;
        let mut index = self.paths.len();
        let path = loop {
            let p = self
                .options
                .dir
                .join(format!("{}-{index:03}.mcap", self.options.name));
            if !p.exists() {
                break p;
            }
            index += 1;
        };
        let file = File::create(&path).map_err(|source| WriteError::Io {
            path: path.clone(),
            source,
        })?;
        let out = Counting {
            inner: BufWriter::with_capacity(256 * 1024, file),
            pos: 0,
            end: 0,
        };
        let compression = self.options.zstd.then_some(mcap::Compression::Zstd);
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("deftgrip-recorder ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_threads(0)
            .chunk_size(Some(self.options.chunk_bytes))
            .create(out)
            .map_err(mcap_err(&path, "header"))?;
        let mut channel_ids = Vec::with_capacity(self.channels.len());
        for c in &self.channels {
            let schema = writer
                .add_schema(&c.schema_name, crate::encode::SCHEMA_ENCODING, &c.schema)
                .map_err(mcap_err(&path, &format!("schema {}", c.schema_name)))?;
            let id = writer
                .add_channel(
                    schema,
                    &c.topic,
                    crate::encode::MESSAGE_ENCODING,
                    &BTreeMap::new(),
                )
                .map_err(mcap_err(&path, &format!("channel {}", c.topic)))?;
            channel_ids.push(id);
        }
        let mut session = self.session.clone();
        session.insert("file_index".into(), self.paths.len().to_string());
        session.insert("opened_ns".into(), now_ns.to_string());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "deftgrip.recording".into(),
                metadata: session,
            })
            .map_err(mcap_err(&path, "metadata deftgrip.recording"))?;
        if !self.graph_text.is_empty() {
            writer
                .attach(&mcap::Attachment {
                    log_time: now_ns,
                    create_time: now_ns,
                    name: "graph.toml".into(),
                    media_type: "application/toml".into(),
                    data: std::borrow::Cow::Borrowed(&self.graph_text),
                })
                .map_err(mcap_err(&path, "attachment graph.toml"))?;
        }
        writer.flush().map_err(mcap_err(&path, "flush"))?;
        self.paths.push(path);
        self.file = Some(OpenFile {
            writer,
            path: self.paths[self.paths.len() - 1].clone(),
            opened_ns: now_ns,
            channel_ids,
            messages: 0,
        });
        Ok(&self.paths[self.paths.len() - 1])
    }

    /// Writes one message on channel `channel` (index into the session's channels).
    pub fn write(
        &mut self,
        channel: usize,
        sequence: u64,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let Some(f) = self.file.as_mut() else {
            return Ok(());
        };
        let header = mcap::records::MessageHeader {
            channel_id: f.channel_ids[channel],
            // MCAP's sequence is 32 bits; the full one is in the message's stamp.
            sequence: sequence as u32,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        f.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_err(&f.path, "message"))?;
        f.messages += 1;
        Ok(())
    }

    /// Messages written to the open file.
    pub fn file_messages(&self) -> u64 {
        self.file.as_ref().map_or(0, |f| f.messages)
    }

    /// Index of the open file in this session.
    pub fn file_index(&self) -> u32 {
        self.paths.len().saturating_sub(1) as u32
    }

    /// Finishes the open chunk and hands it to the OS: after this, a SIGKILL loses nothing
    /// written so far.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        if let Some(f) = self.file.as_mut() {
            f.writer.flush().map_err(mcap_err(&f.path, "flush"))?;
        }
        Ok(())
    }

    /// `true` when the open file reached its size or duration limit at `now_ns`.
    pub fn should_rotate(&self, now_ns: u64) -> bool {
        let Some(f) = self.file.as_ref() else {
            return false;
        };
        let size = f.writer_end();
        (self.options.max_bytes > 0 && size >= self.options.max_bytes)
            || (self.options.max_duration_ns > 0
                && now_ns.saturating_sub(f.opened_ns) >= self.options.max_duration_ns)
    }

    /// Closes the open file: `stats` as metadata, then the summary section and the footer.
    /// Returns the file's path and size.
    pub fn close(&mut self, stats: &SessionStats) -> Result<Option<(PathBuf, u64)>, WriteError> {
        let Some(mut f) = self.file.take() else {
            return Ok(None);
        };
        f.writer
            .write_metadata(&mcap::records::Metadata {
                name: "deftgrip.recorder.stats".into(),
                metadata: stats.metadata(),
            })
            .map_err(mcap_err(&f.path, "metadata deftgrip.recorder.stats"))?;
        f.writer
            .finish()
            .map_err(mcap_err(&f.path, "summary and footer"))?;
        let mut out = f.writer.into_inner();
        out.flush().map_err(|source| WriteError::Io {
            path: f.path.clone(),
            source,
        })?;
        Ok(Some((f.path, out.end)))
    }
}

impl OpenFile {
    /// Bytes in the file so far. `mcap::Writer` gives no access to its sink while it runs, so
    /// the size is read from the file system, which sees every finished chunk.
    fn writer_end(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }
}
