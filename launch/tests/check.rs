//! `deftgrip check` on broken graph files prints the precise error for each: the file, the line
//! and column, the key, what is wrong and what would be accepted.

use std::path::Path;
use std::process::Command;

fn check(file: &str) -> (bool, String) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_deftgrip"))
        .current_dir(dir)
        .args(["check", &format!("tests/graphs/{file}")])
        .env_remove("DEFTGRIP_PREFIX")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).trim().to_string(),
    )
}

fn assert_error(file: &str, expected: &str) {
    let (ok, printed) = check(file);
    assert!(!ok, "{file} must be refused");
    assert_eq!(printed, format!("tests/graphs/{file}:{expected}"));
}

#[test]
fn an_unknown_process_kind_is_named_with_the_known_ones() {
    assert_error(
        "unknown_kind.toml",
        "7:8: process[0].kind: unknown process kind \"tactle\"; known kinds: supervisor, world, camera, tactile, vision, slip, grasp, actuator, arm, fake-mg400, fake-ur, recorder, live, bridge, smoke-producer, smoke-consumer",
    );
}

#[test]
fn an_unknown_service_is_named_with_the_known_ones() {
    let (ok, printed) = check("unknown_service.toml");
    assert!(!ok);
    assert!(
        printed.starts_with("tests/graphs/unknown_service.toml:9:12: process[0].outputs[0]: unknown service \"tactile/samples\"; known services: camera/frame, tactile/sample,"),
        "{printed}"
    );
}

#[test]
fn two_publishers_on_a_command_service_are_refused() {
    assert_error(
        "two_command_publishers.toml",
        "9:12: process[0].outputs[0]: \"grasp/grip_command\" is a command service and admits exactly one publisher, but 2 publish it: grasp, rogue",
    );
}

#[test]
fn a_budget_without_a_unit_is_refused_with_a_hint() {
    assert_error(
        "budget_without_unit.toml",
        "24:10: chain[0].budget: \"80\" has no unit; write e.g. \"80 ms\" (units: ns, us (or µs), ms, s)",
    );
}

#[test]
fn an_input_nobody_publishes_is_refused() {
    assert_error(
        "input_nobody_publishes.toml",
        "11:11: process[0].input[0].service: no process of this graph publishes \"tactile/sample\"; add it to some process's outputs or remove the input",
    );
}

#[test]
fn a_cpu_that_does_not_exist_is_refused() {
    let (ok, printed) = check("cpu_does_not_exist.toml");
    assert!(!ok);
    let cpus = std::thread::available_parallelism().unwrap().get();
    assert_eq!(
        printed,
        format!(
            "tests/graphs/cpu_does_not_exist.toml:9:7: process[0].cpu: CPU 64 does not exist on this machine, which has CPUs 0–{}",
            cpus - 1
        )
    );
}

#[test]
fn a_period_and_a_trigger_together_are_refused() {
    assert_error(
        "period_and_trigger.toml",
        "15:11: process[1]: a process has either a period or a trigger, not both",
    );
}

#[test]
fn a_misspelt_key_is_refused_with_the_accepted_keys() {
    let (ok, printed) = check("unknown_key.toml");
    assert!(!ok);
    assert!(printed.starts_with("tests/graphs/unknown_key.toml:8:1: process[0].perod: unknown field `perod`, expected one of"), "{printed}");
    assert!(printed.contains("`period`"), "{printed}");
}

#[test]
fn a_duplicate_process_name_is_refused() {
    assert_error(
        "duplicate_name.toml",
        "12:8: process[1].name: a second process is called \"tactile\" (process[0], line 6, is the first); process names must be unique",
    );
}

#[test]
fn a_priority_out_of_range_is_refused() {
    assert_error(
        "bad_priority.toml",
        "9:12: process[0].priority: SCHED_FIFO priority 120 is out of range; use 1–99",
    );
}

#[test]
fn an_unknown_unit_in_max_age_is_refused() {
    assert_error(
        "bad_max_age_unit.toml",
        "18:11: process[1].input[0].max_age: unknown unit \"minutes\" in \"20 minutes\" (units: ns, us (or µs), ms, s)",
    );
}

#[test]
fn a_trigger_that_is_not_an_input_is_refused() {
    assert_error(
        "trigger_not_an_input.toml",
        "14:11: process[1].trigger: trigger \"tactile/sample\" is not one of the process's inputs; add an [[process.input]] for it",
    );
}

#[test]
fn a_prefix_that_would_break_file_names_is_refused() {
    assert_error(
        "bad_prefix.toml",
        "3:10: graph.prefix: prefix \"cell/one\" is not valid: use 1–32 ASCII letters, digits, '_' or '-'",
    );
}

#[test]
fn the_shipped_graphs_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let out = Command::new(env!("CARGO_BIN_EXE_deftgrip"))
                .arg("check")
                .arg(&path)
                .env_remove("DEFTGRIP_PREFIX")
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}: {}",
                path.display(),
                String::from_utf8_lossy(&out.stdout)
            );
            n += 1;
        }
    }
    assert!(n >= 1);
}

#[test]
fn a_misspelt_process_param_is_refused_before_anything_starts() {
    let (ok, printed) = check("bad_param.toml");
    assert!(!ok);
    assert!(
        printed.starts_with("tests/graphs/bad_param.toml:12:1: grasp.params.crush_gaurd_n: unknown field `crush_gaurd_n`, expected one of"),
        "{printed}"
    );
    assert!(printed.contains("`crush_guard_n`"), "{printed}");
}

#[test]
fn a_negative_crush_guard_of_the_actuator_is_refused_where_it_is_written() {
    let (ok, printed) = check("negative_crush_guard.toml");
    assert!(!ok, "{printed}");
    assert!(
        printed.starts_with(
            "tests/graphs/negative_crush_guard.toml:16:1: hand.params.safety.crush_guard_n: -4 given;"
        ),
        "{printed}"
    );
}

#[test]
fn an_input_the_process_does_not_read_is_refused_by_its_declared_ports() {
    let (ok, printed) = check("grasp_reads_its_phase.toml");
    assert!(!ok, "{printed}");
    assert!(
        printed.contains("process \"grasp\" does not read grasp/phase (it reads supervisor/order, arm/state, actuator/state, vision/event, slip/state)"),
        "{printed}"
    );
}

#[test]
fn a_process_name_that_would_write_outside_the_run_folder_is_refused() {
    assert_error(
        "process_name_escapes.toml",
        "7:8: process[0].name: process name \"../../x\" is not accepted: use 1–32 characters of a–z, 0–9, '_' and '-', starting with a letter or a digit (it names the process's log file and its iceoryx2 node)",
    );
}

#[test]
fn a_max_age_of_zero_is_refused() {
    assert_error(
        "zero_max_age.toml",
        "20:11: process[1].input[0].max_age: \"0 ns\" is zero, so every message would be rejected as stale; give a duration above zero, e.g. \"50 ms\"",
    );
}

#[test]
fn a_stall_timeout_shorter_than_two_heartbeats_is_refused() {
    assert_error(
        "stall_below_heartbeat.toml",
        "11:1: supervisor.params.stall_ms: 300 ms is shorter than twice the longest a healthy \"producer\" goes between two heartbeats (its period 250ms), so it would be reported stalled; use at least 500 ms",
    );
}

#[test]
fn a_bridge_endpoint_that_is_not_tcp_is_refused_with_the_accepted_form() {
    assert_error(
        "bridge_not_tcp.toml",
        "12:1: bridge.params.connect: \"udp/10.0.0.5:7447\" is not a TCP endpoint; use tcp/IP:port, e.g. \"tcp/127.0.0.1:7447\" (TCP is the only transport this build has)",
    );
}
