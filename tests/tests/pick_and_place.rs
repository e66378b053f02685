//! `deftgrip run` on the simulated cell with two objects: the realtime multi-process graph
//! (supervisor, world, camera, vision, tactile, slip, grasp, actuator, arm) picks and places
//! both, judged by the world's ground truth.
//!
//! Boiled eggs A and B: the two poses the realtime graph carries reliably on a shared 2-core
//! runner (see README.md for the whole table, where the softer foods still fail).

use std::process::Command;

use deftgrip_tests::{bin, repo_root, sim_cell_variant, unique_prefix};

#[test]
fn deftgrip_run_picks_two_boiled_eggs_without_dropping_or_damaging_them() {
    let dir = tempfile::tempdir().unwrap();
    let path = sim_cell_variant(dir.path(), "two-objects.toml", |kind, params| match kind {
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
    });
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
