//! `deftgrip run` on the simulated cell with two objects: the realtime multi-process graph
//! (supervisor, world, camera, vision, tactile, slip, grasp, actuator, arm) picks and places
//! both, judged by the world's ground truth.
//!
//! Boiled eggs A and B: the two poses the realtime graph carries reliably on a shared 2-core
//! runner (see README.md for the whole table, where the softer foods still fail).

use std::process::Command;

use deftgrip_tests::{bin, free_port, repo_root, sim_cell_variant, unique_prefix};

/// One realtime cell at a time: three graphs at once on a 2-core machine would starve each
/// other's processes, which is not what these tests judge.
static ONE_CELL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_cell_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_CELL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `sim-cell.toml` with boiled eggs A and B, two picks, written to `dir/name`.
fn two_eggs(dir: &std::path::Path, name: &str) -> std::path::PathBuf {
    sim_cell_variant(dir, name, |kind, params| match kind {
        "world" => {
            params.insert(
                "objects".into(),
                toml::Value::Array(vec!["boiled_egg_a".into(), "boiled_egg_b".into()]),
            );
        }
        "grasp" => {
            params.insert("picks".into(), toml::Value::Integer(2));
        }
        _ => {}
    })
}

#[test]
fn deftgrip_run_picks_two_boiled_eggs_without_dropping_or_damaging_them() {
    let _turn = one_cell_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let path = two_eggs(dir.path(), "two-objects.toml");
    let run_dir = dir.path().join("run");

    let out = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .arg("run")
        .arg("--graph")
        .arg(&path)
        .args(["--timeout-s", "120", "--run-dir"])
        .arg(&run_dir)
        .env("DEFTGRIP_PREFIX", unique_prefix("pnp"))
        .output()
        .unwrap();
    runtime::node::remove_graph_files(&unique_prefix("pnp"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "deftgrip run failed\n{stdout}\n{stderr}"
    );

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("picks.json")).unwrap())
            .unwrap();
    let rows = summary.as_array().unwrap();
    let objects: Vec<&str> = rows.iter().map(|r| r["object"].as_str().unwrap()).collect();
    assert_eq!(objects, ["boiled_egg_a", "boiled_egg_b"], "{stdout}");
    for r in rows {
        assert_eq!(
            r["success"], true,
            "{} was not carried to the place pose: {r}\n{stdout}",
            r["object"]
        );
        assert_eq!(
            r["damaged"], false,
            "{} was damaged: {r}\n{stdout}",
            r["object"]
        );
    }
    for png in ["forces.png", "phases.png"] {
        assert!(
            run_dir.join(png).metadata().unwrap().len() > 1000,
            "{png} missing or empty"
        );
    }
    // The supervisor wrote its event log and summary into the same run folder.
    assert!(run_dir.join("events.jsonl").is_file());
    assert!(run_dir.join("summary.md").is_file());
}

/// The simulated cell with its arm driven through `protocol`: the arm process talks to the
/// fake controller over TCP, the fake drives the world's arm; judged by the world's truth.
fn pick_through(protocol: arm::cell::Protocol) {
    let _turn = one_cell_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let path = two_eggs(dir.path(), "base.toml");
    let mut graph: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let ports = arm::cell::CellPorts {
        controller: [free_port(), free_port(), free_port()],
        control: free_port(),
    };
    arm::cell::through_protocol(&mut graph, protocol, ports).unwrap();
    let path = dir.path().join(format!("through-{}.toml", protocol.name()));
    std::fs::write(&path, toml::to_string(&graph).unwrap()).unwrap();
    let run_dir = dir.path().join("run");
    let prefix = unique_prefix(&format!("pnp{}", protocol.name()));
    let out = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .args(["run", "--graph"])
        .arg(&path)
        .args(["--timeout-s", "120", "--run-dir"])
        .arg(&run_dir)
        .env("DEFTGRIP_PREFIX", &prefix)
        .output()
        .unwrap();
    runtime::node::remove_graph_files(&prefix);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let arm_log = std::fs::read_to_string(run_dir.join("arm.log")).unwrap_or_default();
    assert!(
        out.status.success(),
        "deftgrip run failed\n{stdout}\n{}\narm.log:\n{arm_log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("picks.json")).unwrap())
            .unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2, "{stdout}");
    for r in rows {
        assert_eq!(
            r["success"], true,
            "not placed: {r}\n{stdout}\narm.log:\n{arm_log}"
        );
        assert_eq!(r["damaged"], false, "damaged: {r}\n{stdout}");
    }
    // The arm's motion went through the protocol: the driver connected and nothing faulted.
    assert!(arm_log.contains("arm controller connected"), "{arm_log}");
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(
        !events.lines().any(|l| l.contains(r#""what":"device""#)),
        "a device fault in a quiet run:\n{events}"
    );
}

#[test]
fn deftgrip_run_through_the_mg400_protocol_places_both_eggs() {
    pick_through(arm::cell::Protocol::Mg400);
}

#[test]
fn deftgrip_run_through_the_ur_protocol_places_both_eggs() {
    pick_through(arm::cell::Protocol::Ur);
}
