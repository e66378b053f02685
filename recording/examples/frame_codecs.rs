//! What each way of storing frames costs on a real recording: every `camera/frame` of the
//! given MCAP file (raw or compressed, as `read::decode_frame` gives it) written again with
//! each codec into an MCAP file of its own (zstd chunks of 64 KiB, as the recorder writes),
//! with the encode time per frame and the file's size; and the recording's other channels
//! alone, to see what the frames leave for the rest.
//!
//! `cargo run --release -p deftgrip-recording --example frame_codecs -- RECORDING.mcap [OUT_DIR]`
//! (OUT_DIR default: a temporary folder, removed at the end).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use recording::encode::{self, FrameScratch, ImageCodec};
use recording::read;
use recording::stats::SessionStats;
use recording::writer::{ChannelDef, Recording, WriterOptions};
use shm_types::FrameHeader;

enum Store {
    Raw,
    Compressed(ImageCodec),
}

fn options(dir: &Path, name: &str) -> WriterOptions {
    WriterOptions {
        dir: dir.to_path_buf(),
        name: name.into(),
        chunk_bytes: 64 * 1024,
        zstd: true,
        max_bytes: 0,
        max_duration_ns: 0,
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() as f64 * q) as usize).min(sorted.len() - 1)]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(input) = args.first() else {
        return Err("usage: frame_codecs RECORDING.mcap [OUT_DIR]".into());
    };
    let tmp = tempfile::tempdir()?;
    let out: PathBuf = args
        .get(1)
        .map_or_else(|| tmp.path().to_path_buf(), PathBuf::from);
    std::fs::create_dir_all(&out)?;

    // The frames, and every other message by channel.
    let mut frames: Vec<(FrameHeader, Vec<u8>)> = Vec::new();
    let mut others: Vec<(String, String, Vec<u8>, u64)> = Vec::new();
    let mut schemas: BTreeMap<String, String> = BTreeMap::new();
    read::read_file(Path::new(input), |m| -> Result<(), read::ReadError> {
        if m.topic == shm_types::service::CAMERA_FRAME.name {
            frames.push(read::decode_frame(m)?);
        } else {
            schemas
                .entry(m.topic.to_string())
                .or_insert_with(|| m.schema_name.to_string());
            others.push((
                m.topic.to_string(),
                m.schema_name.to_string(),
                m.data.to_vec(),
                m.log_time_ns,
            ));
        }
        Ok(())
    })??;
    let Some((first, _)) = frames.first() else {
        return Err(format!("{input} has no camera/frame message").into());
    };
    println!(
        "{input}: {} frames of {}×{} ({}), {} other messages",
        frames.len(),
        first.width_px,
        first.height_px,
        encode::image_encoding(first.pixel_format),
        others.len()
    );
    println!();
    println!(
        "| frames as | MB on disk | KB per frame | encode µs per frame: mean | p50 | p99 | max |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let stores = [
        ("raw", Store::Raw),
        (
            "png 1",
            Store::Compressed(ImageCodec::Png { compression: 1 }),
        ),
        (
            "png 3",
            Store::Compressed(ImageCodec::Png { compression: 3 }),
        ),
        (
            "png 6",
            Store::Compressed(ImageCodec::Png { compression: 6 }),
        ),
        (
            "jpeg 95",
            Store::Compressed(ImageCodec::Jpeg { quality: 95 }),
        ),
        (
            "jpeg 90",
            Store::Compressed(ImageCodec::Jpeg { quality: 90 }),
        ),
        (
            "jpeg 85",
            Store::Compressed(ImageCodec::Jpeg { quality: 85 }),
        ),
        (
            "jpeg 75",
            Store::Compressed(ImageCodec::Jpeg { quality: 75 }),
        ),
    ];
    for (name, store) in &stores {
        let channel = ChannelDef {
            topic: "camera/frame".into(),
            schema_name: match store {
                Store::Raw => encode::RAW_IMAGE.into(),
                Store::Compressed(_) => encode::COMPRESSED_IMAGE.into(),
            },
            schema: match store {
                Store::Raw => encode::raw_image_schema(),
                Store::Compressed(_) => encode::compressed_image_schema(),
            },
        };
        let file = name.replace(' ', "");
        let mut rec = Recording::new(
            options(&out, &file),
            vec![channel],
            BTreeMap::new(),
            Vec::new(),
        );
        rec.open(0)?;
        let mut scratch = FrameScratch::default();
        let mut buf = Vec::new();
        let mut us = Vec::with_capacity(frames.len());
        for (header, pixels) in &frames {
            let t = Instant::now();
            match store {
                Store::Raw => encode::encode_frame(header, pixels, &mut buf),
                Store::Compressed(codec) => {
                    encode::encode_compressed_frame(
                        header,
                        pixels,
                        *codec,
                        &mut scratch,
                        &mut buf,
                    )?;
                }
            }
            us.push(t.elapsed().as_secs_f64() * 1e6);
            rec.write(
                0,
                header.stamp.seq,
                header.stamp.publish_ns,
                header.stamp.publish_ns,
                &buf,
            )?;
        }
        let (path, bytes) = rec.close(&SessionStats::default())?.ok_or("no file")?;
        let mean = us.iter().sum::<f64>() / us.len() as f64;
        us.sort_by(f64::total_cmp);
        println!(
            "| {name} | {:.1} | {:.1} | {mean:.0} | {:.0} | {:.0} | {:.0} |",
            bytes as f64 / 1e6,
            bytes as f64 / 1e3 / frames.len() as f64,
            quantile(&us, 0.5),
            quantile(&us, 0.99),
            us.last().copied().unwrap_or(0.0)
        );
        if args.get(1).is_none() {
            std::fs::remove_file(path)?;
        }
    }

    // The other channels, each alone and all together.
    println!();
    println!("| other channel | messages | MB on disk alone |");
    println!("|---|---:|---:|");
    let topics: Vec<String> = schemas.keys().cloned().collect();
    let mut all_channels = Vec::new();
    for topic in &topics {
        let def = ChannelDef {
            topic: topic.clone(),
            schema_name: schemas[topic].clone(),
            schema: b"{}".to_vec(),
        };
        all_channels.push(def.clone());
        let mut rec = Recording::new(
            options(&out, &format!("only-{}", topic.replace('/', "-"))),
            vec![def],
            BTreeMap::new(),
            Vec::new(),
        );
        rec.open(0)?;
        let mut n = 0;
        for (t, _, data, log) in &others {
            if t == topic {
                rec.write(0, n, *log, *log, data)?;
                n += 1;
            }
        }
        let (path, bytes) = rec.close(&SessionStats::default())?.ok_or("no file")?;
        println!("| {topic} | {n} | {:.2} |", bytes as f64 / 1e6);
        std::fs::remove_file(path)?;
    }
    let mut rec = Recording::new(
        options(&out, "others"),
        all_channels,
        BTreeMap::new(),
        Vec::new(),
    );
    rec.open(0)?;
    for (i, (t, _, data, log)) in others.iter().enumerate() {
        let c = topics.iter().position(|x| x == t).unwrap_or(0);
        rec.write(c, i as u64, *log, *log, data)?;
    }
    let (path, bytes) = rec.close(&SessionStats::default())?.ok_or("no file")?;
    println!(
        "| every other channel together | {} | {:.2} |",
        others.len(),
        bytes as f64 / 1e6
    );
    std::fs::remove_file(path)?;
    Ok(())
}
