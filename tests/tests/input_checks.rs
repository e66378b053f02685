//! A subscriber rejects and counts stale, repeated-sequence, NaN and bad-CRC inputs that
//! really crossed iceoryx2 shared memory, and hands over only the good ones.

use bytemuck::Zeroable;
use runtime::{Input, Node, Output, monotonic_ns};
use shm_types::{RejectReason, Sealed, Stamp, TactileSample, service};
use std::time::Duration;

fn sample(seq: u64, origin_ns: u64, force: f32) -> TactileSample {
    let mut s = TactileSample::zeroed();
    s.stamp = Stamp {
        seq,
        origin_ns,
        publish_ns: origin_ns,
        source: 5,
        epoch: 1,
    };
    s.n_tactels = 2;
    s.force_n[0] = force;
    s.force_n[1] = 1.0;
    s.seal();
    s
}

#[test]
fn a_subscriber_rejects_and_counts_stale_repeated_nan_and_bad_crc_samples() {
    let prefix = format!("checks_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let pub_node = Node::open(&prefix, "garbage", 5).unwrap();
    let sub_node = Node::open(&prefix, "consumer", 6).unwrap();
    let input: Input<TactileSample> = Input::new(
        &sub_node,
        service::TACTILE_SAMPLE,
        Some(Duration::from_millis(20)),
    )
    .unwrap();
    let mut output: Output<TactileSample> =
        Output::new(&pub_node, service::TACTILE_SAMPLE).unwrap();

    let now = monotonic_ns();
    let mut nan = sample(4, now, f32::NAN);
    nan.seal(); // a valid CRC over a NaN: only the finiteness check can catch it
    let mut bad_crc = sample(5, now, 2.0);
    bad_crc.force_n[1] = 3.0; // changed after sealing
    let sent = [
        sample(1, now, 1.0),              // good
        sample(2, now - 50_000_000, 1.0), // 50 ms old: stale
        sample(3, now, 1.5),              // good
        sample(3, now, 1.5),              // repeat
        nan,                              // NaN
        bad_crc,                          // CRC
        sample(2, now, 1.0),              // older sequence: repeat
        sample(9, now, 2.5),              // good, after a gap of 3 (6, 7, 8)
    ];
    for s in sent {
        output.send_raw(s).unwrap();
    }

    let mut accepted = Vec::new();
    while let Some(s) = input.receive(monotonic_ns()).unwrap() {
        accepted.push((s.stamp.seq, s.force_n[0]));
    }
    assert_eq!(accepted, vec![(1, 1.0), (3, 1.5), (9, 2.5)]);
    let c = input.counts();
    assert_eq!(c.accepted, 3);
    assert_eq!(c.rejected(RejectReason::Stale), 1);
    assert_eq!(c.rejected(RejectReason::Repeat), 2);
    assert_eq!(c.rejected(RejectReason::NonFinite), 1);
    assert_eq!(c.rejected(RejectReason::Crc), 1);
    // Sequence 4 (NaN) and 5 (bad CRC) were rejected before sequencing, so 3 → 9 skips 4–8.
    assert_eq!(c.gaps, 5);
}

#[test]
fn a_publisher_stamps_and_seals_what_it_sends() {
    let prefix = format!("stamps_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let node = Node::open(&prefix, "tactile", 3).unwrap();
    let input: Input<TactileSample> = Input::new(&node, service::TACTILE_SAMPLE, None).unwrap();
    let mut output: Output<TactileSample> = Output::new(&node, service::TACTILE_SAMPLE).unwrap();
    let origin = monotonic_ns();
    let mut s = TactileSample::zeroed();
    s.stamp = Stamp::captured_at(origin);
    s.n_tactels = 1;
    for _ in 0..3 {
        output.send(s).unwrap();
    }
    let mut seqs = Vec::new();
    while let Some(r) = input.receive(monotonic_ns()).unwrap() {
        assert_eq!(r.stamp.origin_ns, origin, "origin is kept");
        assert!(r.stamp.publish_ns >= origin);
        assert_eq!(r.stamp.source, 3);
        assert_eq!(r.stamp.epoch, std::process::id());
        assert!(r.crc_ok());
        seqs.push(r.stamp.seq);
    }
    assert_eq!(seqs, vec![1, 2, 3]);
}

#[test]
fn a_command_service_admits_exactly_one_publisher() {
    let prefix = format!("onepub_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let grasp = Node::open(&prefix, "grasp", 1).unwrap();
    let rogue = Node::open(&prefix, "rogue", 2).unwrap();
    let _first: Output<shm_types::GripCommand> =
        Output::new(&grasp, service::GRIP_COMMAND).unwrap();
    let second = Output::<shm_types::GripCommand>::new(&rogue, service::GRIP_COMMAND);
    let err = second.expect_err("a second publisher on a command service must be refused");
    assert!(err.to_string().contains("grasp/grip_command"), "{err}");
}

/// The child's side of [`only_the_graphs_processes_are_heard`]: publishes `n` samples on the
/// prefix in `DG_ADMISSION_PREFIX`, then waits for the parent to read them.
#[test]
fn admission_child_publisher() {
    let Ok(prefix) = std::env::var("DG_ADMISSION_PREFIX") else {
        return; // run as a plain test: nothing to do
    };
    let node = Node::open(&prefix, "stranger", 8).unwrap();
    let mut out: Output<TactileSample> = Output::new(&node, service::TACTILE_SAMPLE).unwrap();
    // Wait until both of the parent's inputs are connected.
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while out.subscribers() < 2 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    for seq in 1..=10 {
        out.send(sample(seq, monotonic_ns(), 1.0)).unwrap();
    }
    println!("SENT");
    // Stay listed as the publisher while the parent reads.
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
}

#[test]
fn only_the_graphs_processes_are_heard() {
    use runtime::Admission;
    use std::io::{BufRead, Write};
    let prefix = format!("admit_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let node = Node::open(&prefix, "consumer", 6).unwrap();
    // As a graph process: the test's child is neither its parent nor its sibling.
    let graph: Input<TactileSample> =
        Input::admitting(&node, service::TACTILE_SAMPLE, None, Admission::Graph).unwrap();
    // As the supervisor: its children are its graph.
    let supervisor: Input<TactileSample> =
        Input::admitting(&node, service::TACTILE_SAMPLE, None, Admission::Children).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "admission_child_publisher", "--nocapture"])
        .env("DG_ADMISSION_PREFIX", &prefix)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let sent = lines
        .by_ref()
        .map_while(Result::ok)
        .any(|l| l.contains("SENT"));
    assert!(sent, "the child publisher never sent");
    let mut heard_by_supervisor = Vec::new();
    while let Some((s, pid)) = supervisor.receive_from(monotonic_ns()).unwrap() {
        assert_eq!(pid, child.id(), "the publisher's process is known");
        heard_by_supervisor.push(s.stamp.seq);
    }
    assert!(
        graph.receive(monotonic_ns()).unwrap().is_none(),
        "a graph input took a stranger's sample"
    );
    let _ = child.stdin.take().unwrap().write_all(b"\n");
    lines.for_each(drop); // the child's test report, to its end
    assert!(child.wait().unwrap().success());
    assert_eq!(heard_by_supervisor, (1..=10).collect::<Vec<u64>>());
    let c = graph.counts();
    assert_eq!(c.rejected(RejectReason::Foreign), 10);
    assert_eq!(c.accepted, 0);
    assert_eq!(supervisor.counts().rejected_total(), 0);
}

/// The children of [`a_sibling_is_heard_only_on_the_topics_the_graph_lets_it_produce`]:
/// `DG_SIBLING_ROLE` = `consumer` (slip, hearing tactile/sample from the graph's producer
/// `tactile` only) or a publisher named by the role (`tactile`, `impostor`).
#[test]
fn sibling_child() {
    use std::io::BufRead;
    let (Ok(prefix), Ok(role)) = (
        std::env::var("DG_SIBLING_PREFIX"),
        std::env::var("DG_SIBLING_ROLE"),
    ) else {
        return; // run as a plain test: nothing to do
    };
    if role == "consumer" {
        let node = Node::open(&prefix, "slip", 4).unwrap();
        let input: Input<TactileSample> =
            Input::from_producers(&node, service::TACTILE_SAMPLE, None, vec!["tactile".into()])
                .unwrap();
        println!("READY");
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        let mut accepted = Vec::new();
        while std::time::Instant::now() < deadline {
            while let Some(s) = input.receive(monotonic_ns()).unwrap() {
                accepted.push(s.board_seq);
            }
            if accepted.len() >= 5 && input.counts().rejected(RejectReason::Foreign) >= 5 {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        println!(
            "HEARD {:?} FOREIGN {}",
            accepted,
            input.counts().rejected(RejectReason::Foreign)
        );
        return;
    }
    let node = Node::open(&prefix, &role, if role == "tactile" { 3 } else { 9 }).unwrap();
    let mut out: Output<TactileSample> = Output::new(&node, service::TACTILE_SAMPLE).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while out.subscribers() < 1 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    for k in 0..5 {
        let mut s = sample(0, monotonic_ns(), 1.0);
        s.board_seq = if role == "tactile" { 100 + k } else { 900 + k };
        out.send(s).unwrap();
    }
    println!("SENT");
    // Stay listed as the publisher until the parent lets go.
    let _ = std::io::stdin().lock().lines().next();
}

#[test]
fn a_sibling_is_heard_only_on_the_topics_the_graph_lets_it_produce() {
    use std::io::{BufRead, Write};
    use std::process::{Command, Stdio};
    let prefix = format!("sibling_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let spawn = |role: &str| {
        Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "sibling_child", "--nocapture"])
            .env("DG_SIBLING_PREFIX", &prefix)
            .env("DG_SIBLING_ROLE", role)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut consumer = spawn("consumer");
    let mut consumer_out = std::io::BufReader::new(consumer.stdout.take().unwrap()).lines();
    assert!(
        consumer_out
            .by_ref()
            .map_while(Result::ok)
            .any(|l| l.contains("READY"))
    );
    let mut publishers: Vec<_> = ["tactile", "impostor"]
        .into_iter()
        .map(|role| {
            let mut c = spawn(role);
            let mut lines = std::io::BufReader::new(c.stdout.take().unwrap()).lines();
            assert!(
                lines
                    .by_ref()
                    .map_while(Result::ok)
                    .any(|l| l.contains("SENT"))
            );
            (c, lines)
        })
        .collect();
    let heard = consumer_out
        .by_ref()
        .map_while(Result::ok)
        .find(|l| l.starts_with("HEARD"))
        .expect("the consumer reported nothing");
    consumer_out.for_each(drop);
    assert!(consumer.wait().unwrap().success());
    for (c, lines) in &mut publishers {
        let _ = c.stdin.take().unwrap().write_all(b"\n");
        lines.for_each(drop);
        assert!(c.wait().unwrap().success());
    }
    // Both publishers are siblings of the consumer (children of this test); only the one the
    // graph names as the topic's producer is heard.
    assert_eq!(heard, "HEARD [100, 101, 102, 103, 104] FOREIGN 5");
}
