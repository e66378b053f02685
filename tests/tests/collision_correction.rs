//! Paper 002 in the realtime graph: `deftgrip run` on the simulated cell with a grasp whose
//! wrist is turned 25° (the lower fingertip comes down on the boiled egg's top). The vision
//! process's collision watch must publish a `Collision` event stamped with a camera frame's
//! capture time, the grasp machine must make a corrective movement (phase `Correct`), approach
//! again and close on the egg, which must not be damaged. The test watches `vision/event` and
//! `grasp/phase` with read-only subscribers of its own under the run's isolation prefix.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use deftgrip_tests::{bin, repo_root, sim_cell_variant, unique_prefix};
use runtime::{Input, Node, monotonic_ns};
use shm_types::{Phase, PhaseEvent, VisionEvent, VisionEventKind, service};

#[test]
fn a_fingertip_landing_on_the_egg_is_seen_and_corrected_before_the_grasp() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_cell_variant(dir.path(), "collision.toml", |kind, params| match kind {
        "world" => {
            params.insert(
                "objects".into(),
                toml::Value::Array(vec!["boiled_egg_a".into()]),
            );
            params.insert(
                "grasp_error".into(),
                toml::from_str::<toml::Table>("tilt_deg = 25.0\ndx_mm = 5.0")
                    .unwrap()
                    .into(),
            );
        }
        "grasp" => {
            params.insert("picks".into(), toml::Value::Integer(1));
            params.insert("correction".into(), "rotation".into());
        }
        _ => {}
    });
    let run_dir = dir.path().join("run");
    let prefix = unique_prefix("coll");
    let _files = runtime::node::GraphFilesGuard(prefix.clone());

    let probe = Node::open(&prefix, "probe", 92).unwrap();
    let events: Input<VisionEvent> = Input::new(&probe, service::VISION_EVENT, None).unwrap();
    let phases: Input<PhaseEvent> = Input::new(&probe, service::PHASE, None).unwrap();
    let mut child = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .arg("run")
        .arg("--graph")
        .arg(&path)
        .args(["--timeout-s", "120", "--run-dir"])
        .arg(&run_dir)
        .env("DEFTGRIP_PREFIX", &prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    let mut collisions = Vec::new();
    let mut seen = Vec::new();
    let until = Instant::now() + Duration::from_secs(150);
    let status = loop {
        let now = monotonic_ns();
        while let Ok(Some(e)) = events.receive(now) {
            if e.kind == VisionEventKind::Collision.code() {
                collisions.push((e, now));
            }
        }
        while let Ok(Some(p)) = phases.receive(now) {
            if let Ok(ph) = Phase::try_from(p.to) {
                seen.push(ph);
            }
        }
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < until, "deftgrip run did not end");
        std::thread::sleep(Duration::from_millis(2));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        status.success(),
        "deftgrip run failed\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (first, received_ns) = collisions
        .first()
        .copied()
        .unwrap_or_else(|| panic!("no Collision event; phases {seen:?}\n{stdout}"));
    // Stamped with the frame: its capture time, before it was received, within a few frames.
    assert!(first.stamp.origin_ns > 0 && first.stamp.origin_ns <= received_ns);
    assert!(
        received_ns - first.stamp.origin_ns < 500_000_000,
        "collision event {} ms after its frame's capture",
        (received_ns - first.stamp.origin_ns) / 1_000_000
    );
    assert!(first.frame_seq > 0, "no frame sequence: {first:?}");
    // The wrist turned +25° lowers the right fingertip: finger 1 collides.
    assert_eq!(first.index, 1, "colliding finger: {first:?}");
    assert!(first.value > 0.5, "a_i / n_i {}", first.value);
    let approach = seen.iter().position(|p| *p == Phase::Approach).unwrap();
    let correct = seen
        .iter()
        .position(|p| *p == Phase::Correct)
        .unwrap_or_else(|| panic!("no corrective movement; phases {seen:?}"));
    assert!(approach < correct);
    // After the corrective movement the hand approaches again and closes on the egg.
    let closed = seen[correct..]
        .iter()
        .position(|p| *p == Phase::Close)
        .unwrap_or_else(|| panic!("no grasp after the correction; phases {seen:?}"));
    assert!(
        seen[correct..correct + closed].contains(&Phase::Approach),
        "phases {seen:?}"
    );

    // Whether the realtime hold then carries the egg is the pick-and-place test's matter; this
    // one requires that the collision and its correction did it no harm.
    let picks: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("picks.json")).unwrap())
            .unwrap();
    let row = &picks.as_array().unwrap()[0];
    assert_eq!(row["damaged"], false, "{row}");
    eprintln!("after the correction: {row}");
}
