//! The quick two-process benchmarks, run for real: the frame benchmark must tell a copy from a
//! loan, the message benchmark must measure the machine's limits beside iceoryx2. These are relationships between series of the same run, not timing goals.

use std::time::Duration;

use perf::bench::{Counts, Options};
use perf::link::FRAME_MAX_BYTES;

/// A test run of the two-process benchmarks under prefix `name<pid>`: no soak, no cell.
fn options(name: &str, counts: Counts, frame_sizes: Vec<usize>) -> Options {
    Options {
        counts,
        mode: "test".into(),
        soak: Duration::ZERO,
        prefix: format!("{name}{}", std::process::id()),
        peer: env!("CARGO_BIN_EXE_deftgrip-bench-peer").into(),
        command: "cargo test -p deftgrip-perf".into(),
        frame_sizes,
        frames_only: false,
        hops_only: false,
        fifo: None,
        fifo_rows: None,
        slip_run: Duration::ZERO,
        vision_frames: 0,
        vision_graph: Duration::ZERO,
        cell_only: false,
        slip_only: false,
        slip_config: None,
    }
}

#[test]
fn the_control_copy_is_slower_than_the_loan_and_the_loan_beats_one_memcpy() {
    let options = Options {
        frames_only: true,
        ..options(
            "perftest",
            Counts {
                frames: 60,
                rounds: 3,
                warmup_frames: 10,
                ..Counts::QUICK
            },
            vec![64 * 1024, FRAME_MAX_BYTES],
        )
    };
    let report = perf::bench::run(&options).expect("the frame benchmark runs");
    let large = report.frames.sizes.last().expect("a large size");
    assert_eq!(large.bytes, FRAME_MAX_BYTES);
    let [loan, control, socket, memcpy] = [0, 1, 2, 3].map(|v| &large.variants[v]);
    for s in [loan, control, socket, memcpy] {
        assert_eq!(s.one_way.count, 60, "{}: every frame measured", s.name);
        assert_eq!(s.errors, 0, "{}: every frame arrived with its tags", s.name);
    }
    // The control run does everything the loan does plus one copy of 3.93 MB.
    assert!(
        control.one_way.p50_ns > loan.one_way.p50_ns,
        "control {:?} vs loan {:?}",
        control.one_way,
        loan.one_way
    );
    // A loan moves no pixels, so it must cost less than copying them once.
    assert!(
        loan.one_way.p50_ns < memcpy.one_way.p50_ns,
        "loan {:?} vs memcpy {:?}",
        loan.one_way,
        memcpy.one_way
    );
    assert!(report.frames.control_over_loan > 1.0);

    // Sections this frames-only run did not measure say so, and the JSON reads back.
    let md = report.to_markdown();
    assert!(
        md.contains("## 3. Vision") && md.contains("## 4. Slip response"),
        "{md}"
    );
    assert_eq!(md.matches("Not measured:").count(), 2, "{md}");
    let json = serde_json::to_string(&report).unwrap();
    let back: perf::report::Report = serde_json::from_str(&json).unwrap();
    assert_eq!(back.frames.sizes.len(), 2);
    assert!(
        !report.memory.shared.is_empty(),
        "the frame service's shared memory is listed"
    );
}

#[test]
fn the_machines_limits_are_measured_beside_iceoryx2_and_set_its_ratios() {
    let options = Options {
        hops_only: true,
        fifo_rows: Some(84),
        ..options(
            "perflimit",
            Counts {
                poll: 3_000,
                wake: 300,
                uds: 300,
                frames: 10,
                rounds: 3,
                warmup_messages: 100,
                warmup_frames: 5,
            },
            vec![64 * 1024],
        )
    };
    let report = perf::bench::run(&options).expect("the two-process benchmarks run");
    let names: Vec<&str> = report
        .messages
        .variants
        .iter()
        .map(|s| s.name.as_str())
        .collect();
    // SCHED_OTHER's six, then SCHED_FIFO's six where the machine grants it (a note says
    // which).
    let fifo = names.len() == 12;
    assert!(names.len() == 6 || fifo, "{names:?}");
    let granted = report.notes.iter().any(|n| n.contains("granted to both"));
    assert_eq!(fifo, granted, "{:?}", report.notes);
    assert!(
        names[6..].iter().all(|n| n.ends_with(", SCHED_FIFO 84")),
        "{names:?}"
    );
    assert!(names[5].starts_with("zenoh"), "{names:?}");
    // Each limit gets as many messages as the iceoryx2 variant it bounds, zenoh as many as the
    // Unix socket, and all arrive.
    let counts: Vec<u64> = report
        .messages
        .variants
        .iter()
        .map(|s| s.one_way.count)
        .collect();
    let six = [3_000, 300, 300, 3_000, 300, 300];
    assert_eq!(&counts[..6], &six, "{names:?}");
    if fifo {
        assert_eq!(&counts[6..], &six, "{names:?}");
    }
    assert!(report.messages.variants.iter().all(|s| s.errors == 0));
    let ratios: Vec<&str> = report
        .targets
        .iter()
        .map(|t| t.what.as_str())
        .filter(|w| w.contains('÷'))
        .collect();
    assert_eq!(ratios.len(), if fifo { 4 } else { 2 }, "{ratios:?}");
    assert!(ratios[0].contains("wake-up") && ratios[1].contains("polling"));
    // The shared page is gone with the run.
    assert!(!perf::raw::path_for(&options.prefix).exists());
}
