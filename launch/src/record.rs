//! `deftgrip record --zenoh ENDPOINT --out DIR`: the station recorder. It writes one MCAP
//! session per cell from what the cells' bridges publish — `DIR/<cell>-000.mcap`, … — with
//! the local recorder's schemas and encoding ([`recording::encode`]), the cell's graph file as
//! the `graph.toml` attachment, and `deftgrip.recorder.stats` counting, per topic and
//! publisher, what arrived and the sequence gaps (what the network or a bridge dropped).
//! `deftgrip replay` reads the files as it reads the recorder's.
//!
//! Times are the cell's: log time is when the bridge read the message from shared memory,
//! publish time the message's own stamp. A cell's messages that arrive before its info are
//! held (up to [`HELD`]) and written once the file is open.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bridge::wire::Info;
use recording::encode::{self, Recordable};
use recording::stats::{SessionStats, TopicStats};
use recording::writer::{ChannelDef, Recording, WriterOptions};
use shm_types::{AnyMessage, Stamp};

use crate::remote::{self, Incoming, Station};

/// Messages of a cell held until its info arrives, at most.
const HELD: usize = 200_000;
/// Open chunks are handed to the OS this often.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// `deftgrip record` options.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The zenoh router (or listening bridge) the cells' bridges reach, e.g. tcp/127.0.0.1:7447.
    /// (On the robot PC the graph's `recorder` process records; this is the station's.)
    #[arg(long)]
    pub zenoh: String,
    /// Folder for the files: `<cell>-000.mcap`, one session per cell.
    #[arg(long)]
    pub out: PathBuf,
    /// Only this cell.
    #[arg(long)]
    pub cell: Option<String>,
    /// Stop after this many seconds (default: at SIGINT or SIGTERM).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Start a new file of a cell once its file has this many megabytes (0: no limit).
    #[arg(long, default_value_t = 1024.0)]
    pub max_file_mb: f64,
}

/// One cell's session.
struct CellFile {
    recording: Recording,
    /// Channel index by topic name.
    channels: HashMap<String, usize>,
    stats: SessionStats,
    scratch: Vec<u8>,
}

fn encoded<T: Recordable>(msg: &AnyMessage, out: &mut Vec<u8>) -> bool {
    match T::unwrap(msg) {
        Some(m) => {
            encode::encode(&m, out);
            true
        }
        None => false,
    }
}

impl CellFile {
    fn new(args: &RecordArgs, info: &Info) -> Result<Self> {
        let mut defs = Vec::new();
        let mut channels = HashMap::new();
        for t in &info.topics {
            let schema = if t.type_name == encode::COMPRESSED_IMAGE {
                Some(encode::compressed_image_schema())
            } else {
                shm_types::with_message_type!(t.type_name.as_str(), T => Some(encode::schema::<T>()),
                    else None)
            };
            let Some(schema) = schema else {
                eprintln!(
                    "deftgrip record: cell \"{}\": {} carries {}, which this station does not know; not recorded",
                    info.cell, t.name, t.type_name
                );
                continue;
            };
            channels.insert(t.name.clone(), defs.len());
            defs.push(ChannelDef {
                topic: t.name.clone(),
                schema_name: t.type_name.clone(),
                schema,
            });
        }
        let mut session = BTreeMap::new();
        session.insert("graph".into(), info.graph.clone());
        session.insert("graph_file".into(), info.graph_file.clone());
        session.insert("prefix".into(), info.prefix.clone());
        session.insert("cell".into(), info.cell.clone());
        session.insert("recorder".into(), "station".into());
        session.insert("zenoh".into(), args.zenoh.clone());
        session.insert("pid".into(), std::process::id().to_string());
        session.insert(
            "topics".into(),
            defs.iter()
                .map(|d| d.topic.as_str())
                .collect::<Vec<_>>()
                .join(","),
        );
        if let Some((format, hz)) = &info.frames {
            session.insert("frames".into(), format.clone());
            session.insert("frame_hz".into(), hz.to_string());
        }
        session.insert(
            "clock".into(),
            "CLOCK_MONOTONIC of the cell (log time: the bridge read the message)".into(),
        );
        let stats = SessionStats {
            files: 1,
            topics: defs.iter().map(|d| TopicStats::new(&d.topic)).collect(),
            ..SessionStats::default()
        };
        let options = WriterOptions {
            dir: args.out.clone(),
            name: info.cell.clone(),
            chunk_bytes: 1024 * 1024,
            zstd: true,
            max_bytes: (args.max_file_mb.max(0.0) * 1e6) as u64,
            max_duration_ns: 0,
        };
        let mut recording =
            Recording::new(options, defs, session, info.graph_toml.clone().into_bytes());
        let path = recording
            .open(runtime::monotonic_ns())
            .with_context(|| format!("opening the file of cell \"{}\"", info.cell))?;
        println!(
            "recording cell \"{}\" (graph \"{}\", {} topics) to {}",
            info.cell,
            info.graph,
            channels.len(),
            path.display()
        );
        Ok(CellFile {
            recording,
            channels,
            stats,
            scratch: Vec::with_capacity(4096),
        })
    }

    fn write(&mut self, incoming: &Incoming) -> Result<()> {
        let (topic, meta) = match incoming {
            Incoming::Message { topic, meta, .. } | Incoming::Frame { topic, meta, .. } => {
                (topic, meta)
            }
            Incoming::Status { .. } => return Ok(()),
        };
        let Some(&channel) = self.channels.get(topic.name) else {
            return Ok(());
        };
        let stamp = Stamp::from(meta.stamp);
        let topic_stats = &mut self.stats.topics[channel];
        topic_stats.received(&stamp);
        let data: &[u8] = match incoming {
            Incoming::Frame { data, .. } => data,
            Incoming::Message { msg, .. } => {
                let ok = shm_types::with_message_type!(meta.type_name.as_str(), T => encoded::<T>(msg, &mut self.scratch),
                    else false);
                if !ok {
                    topic_stats.rejected += 1;
                    return Ok(());
                }
                &self.scratch
            }
            Incoming::Status { .. } => return Ok(()),
        };
        self.recording
            .write(channel, stamp.seq, meta.received_ns, stamp.publish_ns, data)
            .context("writing a message")?;
        topic_stats.written += 1;
        topic_stats.bytes += data.len() as u64;
        Ok(())
    }

    fn stats_now(&mut self) -> SessionStats {
        let mut s = self.stats.clone();
        s.now_ns = runtime::monotonic_ns();
        s.file_index = self.recording.file_index();
        s.file_messages = self.recording.file_messages();
        s
    }

    fn tick(&mut self) -> Result<()> {
        self.recording.flush().context("flushing")?;
        let now = runtime::monotonic_ns();
        if self.recording.should_rotate(now) {
            let stats = self.stats_now();
            self.recording.close(&stats).context("closing a file")?;
            self.stats.files += 1;
            self.recording.open(now).context("opening the next file")?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<Vec<(PathBuf, u64)>> {
        let stats = self.stats_now();
        let last = self.recording.close(&stats).context("closing the file")?;
        let mut out: Vec<(PathBuf, u64)> = self
            .recording
            .paths
            .iter()
            .map(|p| (p.clone(), std::fs::metadata(p).map_or(0, |m| m.len())))
            .collect();
        if let Some((path, size)) = last
            && let Some(e) = out.iter_mut().find(|(p, _)| *p == path)
        {
            e.1 = size;
        }
        Ok(out)
    }
}

/// `deftgrip record --zenoh`.
pub fn command(args: &RecordArgs) -> Result<()> {
    if !(args.max_file_mb.is_finite() && args.max_file_mb >= 0.0) {
        bail!(
            "--max-file-mb {}: give megabytes, 0 for no limit",
            args.max_file_mb
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut station = Station::open(&args.zenoh, args.cell.as_deref())?;
    let mut files: BTreeMap<String, CellFile> = BTreeMap::new();
    let mut held: HashMap<String, Vec<Incoming>> = HashMap::new();
    let mut asked: HashMap<String, Instant> = HashMap::new();
    let mut lost_before_info = 0u64;
    for info in station
        .infos(args.cell.as_deref(), remote::INFO_TIMEOUT)?
        .values()
    {
        files.insert(info.cell.clone(), CellFile::new(args, info)?);
    }
    let start = Instant::now();
    let until = args
        .seconds
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let mut flushed = Instant::now();
    let mut failure = None;
    while !runtime::cycle::termination_requested() && until.is_none_or(|u| Instant::now() < u) {
        if let Some(incoming) = station.recv(Duration::from_millis(50))? {
            let cell = incoming.cell().to_string();
            match files.get_mut(&cell) {
                Some(f) => {
                    if let Err(e) = f.write(&incoming) {
                        failure = Some(e.context(format!("cell \"{cell}\"")));
                        break;
                    }
                }
                None => {
                    let h = held.entry(cell).or_default();
                    if h.len() < HELD {
                        h.push(incoming);
                    } else {
                        lost_before_info += 1;
                    }
                }
            }
        }
        let now = Instant::now();
        let waiting: Vec<String> = held
            .keys()
            .filter(|c| {
                asked
                    .get(*c)
                    .is_none_or(|t| now.duration_since(*t) >= Duration::from_secs(1))
            })
            .cloned()
            .collect();
        for cell in waiting {
            asked.insert(cell.clone(), now);
            if let Some(info) = station
                .infos(Some(&cell), Duration::from_millis(500))?
                .remove(&cell)
            {
                let mut f = CellFile::new(args, &info)?;
                for m in held.remove(&cell).unwrap_or_default() {
                    f.write(&m)?;
                }
                files.insert(cell, f);
            }
        }
        if now.duration_since(flushed) >= FLUSH_EVERY {
            flushed = now;
            for (cell, f) in &mut files {
                if let Err(e) = f.tick() {
                    failure = Some(e.context(format!("cell \"{cell}\"")));
                }
            }
            if failure.is_some() {
                break;
            }
        }
    }
    let mut total = 0u64;
    for (cell, f) in std::mem::take(&mut files) {
        let written: u64 = f.stats.topics.iter().map(|t| t.written).sum();
        let gaps: u64 = f.stats.topics.iter().map(|t| t.gaps).sum();
        total += written;
        let topics = f.stats.topics.clone();
        for (path, size) in f.finish()? {
            println!(
                "cell \"{cell}\": {} ({:.1} MB)",
                path.display(),
                size as f64 / 1e6
            );
        }
        println!("cell \"{cell}\": {written} messages written, {gaps} missing (sequence gaps)");
        for t in topics.iter().filter(|t| t.gaps > 0) {
            println!(
                "  {}: {} written, {} missing{}",
                t.topic,
                t.written,
                t.gaps,
                if t.topic == shm_types::service::CAMERA_FRAME.name {
                    " (frames are bridged at frame_hz, not at the camera's rate)"
                } else {
                    ""
                }
            );
        }
    }
    for (cell, h) in &held {
        eprintln!(
            "deftgrip record: cell \"{cell}\" never answered its info; {} messages not recorded",
            h.len()
        );
    }
    if lost_before_info > 0 {
        eprintln!("deftgrip record: {lost_before_info} messages of cells without info dropped");
    }
    if station.refused > 0 {
        eprintln!(
            "deftgrip record: {} samples refused (see above)",
            station.refused
        );
    }
    if let Some(e) = failure {
        return Err(e);
    }
    if total == 0 {
        bail!(
            "nothing was recorded from {} (is a bridge running and linked to it?)",
            args.zenoh
        );
    }
    Ok(())
}
