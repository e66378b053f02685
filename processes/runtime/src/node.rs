//! Opening an iceoryx2 node under the graph's isolation prefix, and the settings of every
//! service so that every process opens a service with the same parameters.
//!
//! A graph's iceoryx2 files are this user's: they live in the user's own iceoryx2 folder and
//! carry the user's uid in their names (`crate::per_user`), so users on one PC never meet each
//! other's files; every clean-up below removes only this user's files of the graph.

use std::os::unix::ffi::OsStrExt;

use iceoryx2::config::Config;
use iceoryx2::node::{Node as IoxNode, NodeBuilder, NodeState, NodeView};
use iceoryx2::prelude::Path as IoxPath;
use iceoryx2::prelude::*;
use shm_types::service::{self, Payload, Topic};

use crate::{NodeError, OpenError, RuntimeError, per_user};

/// The iceoryx2 service type deftgrip uses: inter-process, shared memory.
pub type Ipc = ipc::Service;

/// One process's node in a graph.
#[derive(Debug)]
pub struct Node {
    node: IoxNode<Ipc>,
    prefix: String,
    name: String,
    id: u32,
    epoch: u32,
}

/// The iceoryx2 configuration of a graph: the default (or the user's iceoryx2 config file) with
/// this user's file prefix of the graph on every file ([`file_prefix`]), so graphs never see
/// each other, and this user's own folder as iceoryx2's root ([`per_user::ipc_root`]), created
/// owner-only when missing.
pub fn graph_config(prefix: &str) -> Result<Config, RuntimeError> {
    let mut config = Config::global_config().clone();
    let file_prefix = file_prefix(prefix);
    config.global.prefix =
        FileName::new(file_prefix.as_bytes()).map_err(|source| NodeError::FilePrefix {
            prefix: prefix.to_string(),
            source,
        })?;
    let root = per_user::ipc_root()?;
    per_user::check_socket_room(&root, &file_prefix)?;
    let root_path = IoxPath::new(root.as_os_str().as_bytes()).map_err(|e| NodeError::Root {
        path: root.clone(),
        uid: per_user::euid(),
        problem: format!("is not a path iceoryx2 accepts ({e})"),
    })?;
    config.global.set_root_path(&root_path);
    Ok(config)
}

/// The start of the name of every iceoryx2 file of graph `prefix` this user creates, in
/// `/dev/shm` and in iceoryx2's folder: `dg_<prefix>_u<uid>_`.
pub fn file_prefix(prefix: &str) -> String {
    per_user::file_prefix(prefix)
}

/// The iceoryx2 folder of `config`: this user's, when [`graph_config`] made it.
fn root_of(config: &Config) -> std::path::PathBuf {
    std::path::PathBuf::from(config.global.root_path().to_string())
}

impl Node {
    /// Opens the node `name` with node id `id` (its index in the graph file) under `prefix`.
    pub fn open(prefix: &str, name: &str, id: u32) -> Result<Self, RuntimeError> {
        if !service::valid_prefix(prefix) {
            return Err(NodeError::Prefix {
                prefix: prefix.to_string(),
            }
            .into());
        }
        per_user::check_prefix_free(prefix)?;
        let config = graph_config(prefix)?;
        let node_name = NodeName::new(name).map_err(|source| NodeError::Name {
            name: name.to_string(),
            source,
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<Ipc>()
            .map_err(|source| NodeError::Create {
                name: name.to_string(),
                prefix: prefix.to_string(),
                source,
            })?;
        Ok(Node {
            node,
            prefix: prefix.to_string(),
            name: name.to_string(),
            id,
            epoch: std::process::id(),
        })
    }

    /// The iceoryx2 node.
    pub fn iceoryx(&self) -> &IoxNode<Ipc> {
        &self.node
    }

    /// The graph prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The process name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Node id written into every stamp's `source`.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Publisher instance written into every stamp's `epoch` (the process id).
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// The iceoryx2 name of `topic` in this graph.
    pub fn service_name(&self, topic: &Topic) -> Result<ServiceName, OpenError> {
        let full = service::full_name(&self.prefix, topic);
        ServiceName::new(&full).map_err(|source| OpenError::Name {
            service: full,
            source,
        })
    }

    /// The iceoryx2 name of this graph's `deftgrip ctl` request-response service
    /// ([`service::CTL`]).
    pub fn ctl_service_name(&self) -> Result<ServiceName, OpenError> {
        let full = service::ctl_name(&self.prefix);
        ServiceName::new(&full).map_err(|source| OpenError::Name {
            service: full,
            source,
        })
    }
}

/// How many samples a subscriber of `topic` keeps before the oldest is overwritten.
pub fn buffer_size(topic: &Topic) -> usize {
    match topic.payload {
        Payload::Frame => 2,
        Payload::Message(_) if topic == &service::HEARTBEAT || topic == &service::HEALTH => 64,
        Payload::Message(_) => 16,
    }
}

/// How many publishers `topic` admits: exactly one for command services (DESIGN §5).
pub fn max_publishers(topic: &Topic) -> usize {
    if topic.command {
        1
    } else if topic == &service::HEARTBEAT || topic == &service::HEALTH {
        32
    } else {
        4
    }
}

/// Subscribers a service admits (the consumers, the supervisor, the recorder, tools).
pub const MAX_SUBSCRIBERS: usize = 16;
/// Nodes that may open one service.
pub const MAX_NODES: usize = 40;

/// A node seen in the graph's node list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeSeen {
    /// Node name (the process name).
    pub name: String,
    /// OS process id, when known.
    pub pid: Option<u32>,
    /// `false` when the process is dead and its resources are stale.
    pub alive: bool,
    /// The executable the process runs (`/proc/<pid>/exe`), when it is alive and readable.
    pub exe: Option<std::path::PathBuf>,
}

fn pid_of(id: &iceoryx2::identifiers::UniqueNodeId) -> Option<u32> {
    id.pid::<Ipc>().ok().map(|p| p.value() as u32)
}

/// Lists the nodes of the graph under `prefix`.
pub fn list_nodes(prefix: &str) -> Result<Vec<NodeSeen>, RuntimeError> {
    let config = graph_config(prefix)?;
    let mut seen = Vec::new();
    IoxNode::<Ipc>::list(&config, |state| {
        let (name, pid, alive) = match &state {
            NodeState::Alive(v) => (
                v.details().as_ref().map(|d| d.name().to_string()),
                pid_of(v.id()),
                true,
            ),
            NodeState::Dead(v) => (
                v.details().as_ref().map(|d| d.name().to_string()),
                pid_of(v.id()),
                false,
            ),
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => (None, pid_of(id), false),
        };
        let exe = pid
            .filter(|_| alive)
            .and_then(|p| std::fs::read_link(format!("/proc/{p}/exe")).ok());
        seen.push(NodeSeen {
            name: name.unwrap_or_default(),
            pid,
            alive,
            exe,
        });
        CallbackProgression::Continue
    })
    .map_err(|source| NodeError::List {
        prefix: prefix.to_string(),
        root: root_of(&config),
        source,
    })?;
    Ok(seen)
}

/// Removes the shared-memory resources of every dead node of the graph; returns how many
/// nodes were cleaned.
pub fn cleanup_dead_nodes(prefix: &str) -> Result<usize, RuntimeError> {
    let config = graph_config(prefix)?;
    let mut cleaned = 0;
    IoxNode::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(dead) = state
            && dead.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|source| NodeError::List {
        prefix: prefix.to_string(),
        root: root_of(&config),
        source,
    })?;
    Ok(cleaned)
}

/// What [`cleanup_dead_nodes_within`] achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cleanup {
    /// Every dead node was visited; this many were cleaned (capped at 250).
    Done(usize),
    /// The clean-up did not finish within its limit and was killed.
    Stuck,
    /// The clean-up could not run (the fork failed, or listing the nodes failed).
    Failed,
}

/// [`cleanup_dead_nodes`] with an upper bound on its time, for callers that must go on.
///
/// A SIGKILL in the middle of a service's creation can leave what iceoryx2's stale-node
/// clean-up waits on without end (an empty segment, which [`remove_empty_segments`] removes,
/// is the case seen; callers remove those first). The clean-up therefore also runs in a
/// forked child that is killed after `limit`. A killed cleaner leaves
/// the dead node marked "a cleaner crashed during clean-up", which every later clean-up (the
/// ones iceoryx2 runs when a node is created or dropped included) skips at once, so the graph
/// starts; the stale resources of that one node stay until the files are removed.
///
/// A prefix under which another user's graph runs is not cleaned: the refusal is logged as an
/// error naming that user ([`per_user::check_prefix_free`]) and the result is `Failed`.
pub fn cleanup_dead_nodes_within(prefix: &str, limit: std::time::Duration) -> Cleanup {
    use std::time::Instant;
    if !prefix_free_or_logged(prefix) {
        return Cleanup::Failed;
    }
    // SAFETY: the child only runs the clean-up and leaves with `_exit`, never returning into
    // the parent's code; the parent waits for it below.
    let pid = unsafe { libc::fork() };
    if pid < 0 {
        return Cleanup::Failed;
    }
    if pid == 0 {
        let code = match cleanup_dead_nodes(prefix) {
            Ok(n) => n.min(250) as i32,
            Err(_) => 255,
        };
        // SAFETY: `_exit` ends the child without running the parent's destructors or atexit
        // handlers.
        unsafe { libc::_exit(code) };
    }
    let until = Instant::now() + limit;
    loop {
        let mut status = 0;
        // SAFETY: `pid` is this process's own child; `status` is a valid out-pointer.
        let r = unsafe { libc::waitpid(pid, &mut status, libc::WNOHANG) };
        if r == pid {
            return match libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status)) {
                Some(255) | None => Cleanup::Failed,
                Some(n) => Cleanup::Done(n as usize),
            };
        }
        if r < 0 {
            return Cleanup::Failed;
        }
        if Instant::now() >= until {
            // SAFETY: as above; the child is reaped right after the kill.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::waitpid(pid, &mut status, 0);
            }
            return Cleanup::Stuck;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Whether no other user's graph runs under `prefix`; logs who holds it when one does, and a
/// warning for another user's leftover files of the prefix (which do not disturb this graph).
fn prefix_free_or_logged(prefix: &str) -> bool {
    match per_user::check_prefix_free(prefix) {
        Ok(stale) => {
            for holder in stale {
                tracing::warn!(
                    "{SHM}/{stem}* are leftovers of graph prefix \"{prefix}\" by {user}, of whom no deftgrip process runs; they do not disturb this graph, and that user or root can remove them",
                    SHM = per_user::SHM_DIR,
                    stem = per_user::file_prefix_for(prefix, holder.uid),
                    user = holder.user()
                );
            }
            true
        }
        Err(e) => {
            tracing::error!("{e}");
            false
        }
    }
}

/// Removes the graph's services whose creation never finished (the creator was killed
/// half-way) and that are older than `min_age`; returns how many were removed.
///
/// iceoryx2 marks a finished static service file read-only; one still writable by its owner
/// is unfinished. While it exists every open of the service waits iceoryx2's creation timeout
/// and then fails with `HangsInCreation`, and nothing in iceoryx2 removes it. A creator that
/// is alive finishes in far less than the timeout, so a file older than it is a leftover. Its
/// shared-memory segments (same service hash) go with it.
pub fn remove_unfinished_services(prefix: &str, min_age: std::time::Duration) -> usize {
    use std::os::unix::fs::MetadataExt;
    use std::path::PathBuf;

    let Ok(config) = graph_config(prefix) else {
        return 0;
    };
    let mut removed = remove_empty_segments(prefix, min_age);
    let services = root_of(&config).join("services");
    let name_prefix = file_prefix(prefix);
    let Ok(entries) = std::fs::read_dir(&services) else {
        return removed;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(hash) = name
            .strip_prefix(&name_prefix)
            .and_then(|r| r.split('.').next())
            .map(str::to_string)
        else {
            continue;
        };
        let Ok(meta) = e.metadata() else { continue };
        let old = older_than(&meta, min_age);
        if meta.mode() & 0o200 == 0 || !old {
            continue;
        }
        tracing::warn!(
            "removing the unfinished service file {}",
            e.path().display()
        );
        if std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
        let stem = format!("{name_prefix}{hash}");
        for dir in [PathBuf::from(per_user::SHM_DIR), services.clone()] {
            if let Ok(files) = std::fs::read_dir(&dir) {
                for f in files.flatten() {
                    if f.file_name().to_string_lossy().starts_with(&stem) {
                        let _ = std::fs::remove_file(f.path());
                    }
                }
            }
        }
    }
    removed
}

/// Whether the file of `meta` was last modified `min_age` or more ago.
fn older_than(meta: &std::fs::Metadata, min_age: std::time::Duration) -> bool {
    meta.modified()
        .ok()
        .and_then(|m| m.elapsed().ok())
        .is_some_and(|age| age >= min_age)
}

/// Removes the graph's shared-memory segments of size zero older than `min_age`; returns how
/// many were removed.
///
/// A process killed between creating a segment and sizing it leaves an empty, write-only
/// file. iceoryx2 (0.10) waits for such a segment to be mapped without any time limit: every
/// later open of the service, and the dead-node clean-up that iceoryx2 runs whenever a node is
/// created, would hang on it. A live creator sizes its segment at once, so an empty one older
/// than a moment is a leftover; where nothing of the graph runs, any empty one is.
pub fn remove_empty_segments(prefix: &str, min_age: std::time::Duration) -> usize {
    let name_prefix = file_prefix(prefix);
    let Ok(entries) = std::fs::read_dir(per_user::SHM_DIR) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        if !e.file_name().to_string_lossy().starts_with(&name_prefix) {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        let old = older_than(&meta, min_age);
        if meta.is_file() && meta.len() == 0 && old {
            tracing::warn!(
                "removing the empty shared-memory segment {} (its creator was killed)",
                e.path().display()
            );
            if std::fs::remove_file(e.path()).is_ok() {
                removed += 1;
            }
        }
    }
    removed
}

/// Removes this user's files of graph `prefix` from `/dev/shm` and from iceoryx2's folder (its
/// event sockets, its services, its nodes' tags and monitors), for a graph of which nothing
/// runs any more: the end of a test. iceoryx2 itself keeps the node counter of a prefix
/// (`….global_mgmt`) after the last node, and a killed process's resources until a clean-up.
/// Returns how many were removed.
pub fn remove_graph_files(prefix: &str) -> usize {
    use std::path::Path;
    let name_prefix = file_prefix(prefix);
    let remove_in = |dir: &Path| -> usize {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return 0;
        };
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&name_prefix))
            .filter(|e| std::fs::remove_file(e.path()).is_ok())
            .count()
    };
    let mut removed = remove_in(Path::new(per_user::SHM_DIR));
    if let Ok(config) = graph_config(prefix) {
        let root = root_of(&config);
        // Event sockets live in the root, a killed node's monitor files beside the node folders.
        removed += remove_in(&root);
        removed += remove_in(&root.join("services"));
        removed += remove_in(&root.join("nodes"));
        if let Ok(nodes) = std::fs::read_dir(root.join("nodes")) {
            for node in nodes.flatten() {
                removed += remove_in(&node.path());
                // Only a node folder left empty goes (another graph's stays).
                let _ = std::fs::remove_dir(node.path());
            }
        }
    }
    removed
}

/// Calls [`remove_graph_files`] for its prefix when dropped: made before a test's nodes, it goes
/// after them, also when the test fails.
#[derive(Debug)]
pub struct GraphFilesGuard(pub String);

impl Drop for GraphFilesGuard {
    fn drop(&mut self) {
        remove_graph_files(&self.0);
    }
}

/// iceoryx2's creation timeout in the graph's configuration: how long an open waits for a
/// service that is being created before it fails with `HangsInCreation`.
pub fn creation_timeout(prefix: &str) -> std::time::Duration {
    graph_config(prefix).map_or(std::time::Duration::from_secs(1), |c| {
        c.global.creation_timeout
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_graphs_empty_segments_older_than_the_limit_are_removed() {
        let prefix = format!("t_empty_{}", std::process::id());
        let ours = file_prefix(&prefix);
        let empty = format!("/dev/shm/{ours}abc.dynamic");
        let full = format!("/dev/shm/{ours}def.dynamic");
        let other = format!("/dev/shm/{}abc.dynamic", file_prefix(&format!("{prefix}x")));
        std::fs::write(&empty, b"").unwrap();
        std::fs::write(&full, b"data").unwrap();
        std::fs::write(&other, b"").unwrap();
        let hour = std::time::Duration::from_secs(3600);
        assert_eq!(remove_empty_segments(&prefix, hour), 0);
        assert_eq!(remove_empty_segments(&prefix, std::time::Duration::ZERO), 1);
        assert!(!std::path::Path::new(&empty).exists());
        assert!(std::path::Path::new(&full).exists());
        assert!(
            std::path::Path::new(&other).exists(),
            "another graph's file"
        );
        for f in [full, other] {
            std::fs::remove_file(f).unwrap();
        }
    }

    /// A process killed with its node open leaves a dead node; the bounded clean-up removes it
    /// and a second one finds nothing left.
    #[test]
    fn the_bounded_cleanup_removes_a_killed_processs_node() {
        let prefix = format!("t_cleanup_{}", std::process::id());
        // SAFETY: the child opens a node and stops itself with SIGKILL; it never returns.
        let pid = unsafe { libc::fork() };
        assert!(pid >= 0);
        if pid == 0 {
            let node = Node::open(&prefix, "doomed", 0);
            // SAFETY: ends the child at once, as a kill would, with its node open.
            unsafe {
                if node.is_err() {
                    libc::_exit(3);
                }
                libc::kill(libc::getpid(), libc::SIGKILL);
                libc::_exit(4);
            }
        }
        let mut status = 0;
        // SAFETY: `pid` is this test's own child.
        assert_eq!(unsafe { libc::waitpid(pid, &mut status, 0) }, pid);
        assert!(
            libc::WIFSIGNALED(status),
            "the child could not open its node"
        );
        let limit = std::time::Duration::from_secs(30);
        assert_eq!(cleanup_dead_nodes_within(&prefix, limit), Cleanup::Done(1));
        assert_eq!(cleanup_dead_nodes_within(&prefix, limit), Cleanup::Done(0));
        assert!(list_nodes(&prefix).unwrap().is_empty());
        // The graph-wide management segment the child's node created stays with the prefix.
        assert!(remove_graph_files(&prefix) >= 1);
    }

    #[test]
    fn the_graph_files_in_iceoryx2s_folder_go_with_the_prefix_and_no_others() {
        let prefix = format!("t_files_{}", std::process::id());
        let root = root_of(&graph_config(&prefix).unwrap());
        std::fs::create_dir_all(root.join("nodes")).unwrap();
        let stem = file_prefix(&prefix);
        let ours = [
            root.join(format!("{stem}1.event")),
            root.join("nodes").join(format!("{stem}2.node_monitor")),
        ];
        let other = root.join(format!("{}3.event", file_prefix(&format!("{prefix}x"))));
        for f in ours.iter().chain([&other]) {
            std::fs::write(f, b"").unwrap();
        }
        assert_eq!(remove_graph_files(&prefix), 2);
        assert!(ours.iter().all(|f| !f.exists()));
        assert!(other.exists(), "another prefix's file was removed");
        std::fs::remove_file(other).unwrap();
    }
}
