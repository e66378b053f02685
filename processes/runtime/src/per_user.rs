//! Each user's own iceoryx2 folder and shared-memory file names, so that several users run
//! graphs on one PC without meeting each other's files, and the user whose graph holds a
//! prefix is named when another one asks for it.
//!
//! iceoryx2 keeps its static files (services, nodes, event sockets) under its root folder and
//! its shared memory in `/dev/shm`, where only the file prefix separates one graph from
//! another. A graph's files therefore carry the user in both places: the root folder is
//! [`ipc_root`] (`/tmp/dg-<uid>`, owner-only), the file prefix is [`file_prefix`]
//! (`dg_<graph prefix>_u<uid>_`).

use std::collections::BTreeSet;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use crate::NodeError;

/// Environment variable naming the folder for iceoryx2's files instead of `/tmp/dg-<uid>`.
/// It must be absolute, and is created owner-only when missing; every process of a graph and
/// every tool that watches it must see the same value.
pub const IPC_ROOT_ENV: &str = "DEFTGRIP_IPC_ROOT";

/// Where POSIX shared memory lives on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// The longest path a Unix socket may have on Linux (`sun_path` holds 108 bytes, the last a
/// NUL); iceoryx2's event sockets live in the root folder.
const SOCKET_PATH_MAX: usize = 107;

/// The longest event socket name iceoryx2 puts after the file prefix: a 128-bit id in decimal
/// (39 digits) and `.event`.
const SOCKET_NAME_MAX: usize = 39 + ".event".len();

/// The effective user id of this process: the owner of every file it creates.
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The prefix of every iceoryx2 file of graph `prefix` that this user creates:
/// `dg_<prefix>_u<uid>_`.
pub fn file_prefix(prefix: &str) -> String {
    file_prefix_for(prefix, euid())
}

/// The file prefix of graph `prefix` for user `uid` (see [`file_prefix`]).
pub fn file_prefix_for(prefix: &str, uid: u32) -> String {
    format!("{}{uid}_", any_user_stem(prefix))
}

/// What the file names of graph `prefix` start with whoever the user: `dg_<prefix>_u`.
pub fn any_user_stem(prefix: &str) -> String {
    format!("dg_{prefix}_u")
}

/// The iceoryx2 folder of a user who does not set [`IPC_ROOT_ENV`]. Short on purpose: event
/// sockets under it must fit [`SOCKET_PATH_MAX`].
pub fn default_root(uid: u32) -> PathBuf {
    PathBuf::from(format!("/tmp/dg-{uid}"))
}

/// This user's iceoryx2 folder ([`IPC_ROOT_ENV`], else [`default_root`]), created owner-only
/// (0700) when missing. Refused when it is a symbolic link, not a folder, or another user's.
pub fn ipc_root() -> Result<PathBuf, NodeError> {
    let uid = euid();
    let root = match std::env::var_os(IPC_ROOT_ENV) {
        Some(value) if !value.is_empty() => {
            let path = PathBuf::from(&value);
            if !path.is_absolute() {
                return Err(NodeError::Root {
                    path,
                    uid,
                    problem: format!("(from {IPC_ROOT_ENV}) is not an absolute path"),
                });
            }
            path
        }
        _ => default_root(uid),
    };
    ensure_private_dir(&root, uid)?;
    Ok(root)
}

/// Makes `path` a folder of `uid` that nobody else may enter: created 0700 when missing, its
/// mode narrowed to 0700 when it is that user's; an error otherwise.
fn ensure_private_dir(path: &Path, uid: u32) -> Result<(), NodeError> {
    let refuse = |problem: String| NodeError::Root {
        path: path.to_path_buf(),
        uid,
        problem,
    };
    if let Err(e) = std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(path)
        && e.kind() != std::io::ErrorKind::AlreadyExists
    {
        return Err(refuse(format!("cannot be created: {e}")));
    }
    let meta =
        std::fs::symlink_metadata(path).map_err(|e| refuse(format!("cannot be read: {e}")))?;
    if meta.file_type().is_symlink() {
        return Err(refuse("is a symbolic link".into()));
    }
    if !meta.is_dir() {
        return Err(refuse("is not a folder".into()));
    }
    if meta.uid() != uid {
        return Err(refuse(format!(
            "belongs to {}, not to this user",
            describe_user(meta.uid())
        )));
    }
    if meta.mode() & 0o077 != 0 {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700))
            .map_err(|e| refuse(format!("cannot be made owner-only: {e}")))?;
    }
    Ok(())
}

/// Makes every file and folder this process creates from now on owner-only (umask 077), as
/// the supervisor does before anything else: a tool that is the first to open a graph's prefix
/// (`deftgrip run`, `top`, `echo`, `ctl`) would otherwise create iceoryx2 files others can read.
pub fn owner_only_files() {
    // SAFETY: umask only sets the process's file mode creation mask; it cannot fail.
    unsafe { libc::umask(0o077) };
}

/// Refuses a root folder under which iceoryx2's event sockets of `file_prefix` could be longer
/// than a Unix socket path may be.
pub fn check_socket_room(root: &Path, file_prefix: &str) -> Result<(), NodeError> {
    let longest = root.as_os_str().len() + 1 + file_prefix.len() + SOCKET_NAME_MAX;
    if longest > SOCKET_PATH_MAX {
        return Err(NodeError::SocketPath {
            root: root.to_path_buf(),
            file_prefix: file_prefix.to_string(),
            longest,
            max: SOCKET_PATH_MAX,
        });
    }
    Ok(())
}

/// Another user with files of a graph prefix in `/dev/shm`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// The files' owner.
    pub uid: u32,
    /// That user's deftgrip processes that run (the launcher and the process binaries); empty
    /// when the files are a stopped graph's leftovers.
    pub pids: Vec<u32>,
}

impl Holder {
    /// "user NAME (uid N)".
    pub fn user(&self) -> String {
        describe_user(self.uid)
    }
}

/// Refuses graph `prefix` when another user's graph runs under it: that user has files of the
/// prefix in `/dev/shm` and deftgrip processes that run. Returns the other users whose files
/// are only leftovers (no deftgrip process of theirs runs); they do not disturb this user's
/// graph, whose files have other names.
pub fn check_prefix_free(prefix: &str) -> Result<Vec<Holder>, NodeError> {
    let holders: Vec<Holder> = other_owners(Path::new(SHM_DIR), prefix, euid())
        .into_iter()
        .map(|uid| Holder {
            uid,
            pids: deftgrip_pids_of(uid),
        })
        .collect();
    if let Some(running) = holders.iter().find(|h| !h.pids.is_empty()) {
        return Err(NodeError::InUse {
            prefix: prefix.to_string(),
            user: running.user(),
            pids: running.pids.clone(),
        });
    }
    Ok(holders)
}

/// Owners other than `me` of files in `dir` named with graph `prefix` and their owner's uid
/// (`dg_<prefix>_u<owner>_…`). The uid in the name must be the owner's, so a graph whose
/// prefix merely starts with `<prefix>_u<digits>` is not taken for this one.
fn other_owners(dir: &Path, prefix: &str, me: u32) -> BTreeSet<u32> {
    let stem = any_user_stem(prefix);
    let Ok(entries) = std::fs::read_dir(dir) else {
        return BTreeSet::new();
    };
    entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let named: u32 = name.strip_prefix(&stem)?.split_once('_')?.0.parse().ok()?;
            let owner = e.metadata().ok()?.uid();
            (owner == named && owner != me).then_some(owner)
        })
        .collect()
}

/// Processes of user `uid` (effective) whose program is a deftgrip binary, from `/proc`.
fn deftgrip_pids_of(uid: u32) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut pids: Vec<u32> = entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| effective_uid_of(*pid) == Some(uid))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| is_deftgrip_command(&c))
        })
        .collect();
    pids.sort_unstable();
    pids
}

/// The effective uid on the `Uid:` line of `/proc/<pid>/status`.
fn effective_uid_of(pid: u32) -> Option<u32> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("Uid:"))?;
    line.split_whitespace().nth(2)?.parse().ok()
}

/// Whether a `/proc/<pid>/cmdline` is a deftgrip program's (`deftgrip`, `deftgrip-<kind>`).
fn is_deftgrip_command(cmdline: &[u8]) -> bool {
    let program = cmdline.split(|b| *b == 0).next().unwrap_or_default();
    Path::new(std::ffi::OsStr::from_bytes(program))
        .file_name()
        .is_some_and(|name| name.as_bytes().starts_with(b"deftgrip"))
}

/// The graph file a process of a graph runs: the `--graph` argument of a
/// `deftgrip-supervisor` or of a process binary started with `--process`, made absolute
/// against the process's working folder. `None` for any other program (an observer such as
/// `deftgrip top`, a test's probe) and for a process that is gone or not this user's to read.
pub fn graph_file_of(pid: u32) -> Option<PathBuf> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let cwd = std::fs::read_link(format!("/proc/{pid}/cwd")).ok();
    graph_file_in(&cmdline, cwd.as_deref())
}

/// [`graph_file_of`] from a `/proc/<pid>/cmdline` and the working folder.
fn graph_file_in(cmdline: &[u8], cwd: Option<&Path>) -> Option<PathBuf> {
    let args: Vec<&[u8]> = cmdline
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .collect();
    let program = Path::new(std::ffi::OsStr::from_bytes(args.first()?));
    let name = program.file_name()?.as_bytes();
    let member = args
        .iter()
        .any(|a| *a == b"--process" || a.starts_with(b"--process="));
    if !(name == b"deftgrip-supervisor" || (name.starts_with(b"deftgrip-") && member)) {
        return None;
    }
    let value = args.iter().enumerate().find_map(|(i, a)| {
        if *a == b"--graph" {
            args.get(i + 1).copied()
        } else {
            a.strip_prefix(b"--graph=")
        }
    })?;
    let path = Path::new(std::ffi::OsStr::from_bytes(value));
    let path = if path.is_absolute() {
        path.to_path_buf()
    } else {
        cwd?.join(path)
    };
    Some(std::fs::canonicalize(&path).unwrap_or(path))
}

/// Checks the folders of this user's iceoryx2 folder `root` (the root and every folder under
/// it): a folder of this user open to group or others is narrowed to owner-only (0700), as
/// [`ipc_root`] does with the root; a symbolic link, or a folder of another user, is a
/// problem, returned in words with its path.
pub fn check_private_folders(root: &Path) -> Vec<String> {
    let uid = euid();
    let mut problems = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let meta = match std::fs::symlink_metadata(&dir) {
            Ok(m) => m,
            Err(e) => {
                problems.push(format!("{}: cannot be read: {e}", dir.display()));
                continue;
            }
        };
        if meta.file_type().is_symlink() {
            problems.push(format!(
                "{}: is a symbolic link (a folder of this user is expected)",
                dir.display()
            ));
            continue;
        }
        if meta.uid() != uid {
            problems.push(format!(
                "{}: belongs to {}, not to this user ({})",
                dir.display(),
                describe_user(meta.uid()),
                describe_user(uid)
            ));
            continue;
        }
        if meta.mode() & 0o077 != 0
            && let Err(e) = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))
        {
            problems.push(format!(
                "{}: mode {:o} cannot be made owner-only: {e}",
                dir.display(),
                meta.mode() & 0o777
            ));
        }
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir() || t.is_symlink()) {
                stack.push(e.path());
            }
        }
    }
    problems
}

/// The iceoryx2 config files iceoryx2 0.10 reads by itself when a process first asks for its
/// global config (`Config::global_config`), in its order: `config/iceoryx2.toml` in the
/// working folder, `<home>/.config/iceoryx2/iceoryx2.toml` (the home in `/etc/passwd`),
/// `/etc/iceoryx2/iceoryx2.toml` — those that exist. The first one that parses is used by
/// every process started in this working folder by this user.
pub fn implicit_iceoryx2_configs() -> Vec<PathBuf> {
    let mut candidates = vec![PathBuf::from("config/iceoryx2.toml")];
    if let Some(home) = home_of(euid()) {
        candidates.push(home.join(".config/iceoryx2/iceoryx2.toml"));
    }
    candidates.push(PathBuf::from("/etc/iceoryx2/iceoryx2.toml"));
    candidates
        .into_iter()
        .filter(|p| p.is_file())
        .map(|p| std::fs::canonicalize(&p).unwrap_or(p))
        .collect()
}

/// The home folder `/etc/passwd` gives `uid`.
fn home_of(uid: u32) -> Option<PathBuf> {
    let passwd = std::fs::read_to_string("/etc/passwd").ok()?;
    passwd.lines().find_map(|line| {
        let fields: Vec<&str> = line.split(':').collect();
        let id: u32 = fields.get(2)?.parse().ok()?;
        if id == uid {
            fields.get(5).map(PathBuf::from)
        } else {
            None
        }
    })
}

/// "user NAME (uid N)", or "uid N" when `/etc/passwd` does not name it.
pub fn describe_user(uid: u32) -> String {
    match user_name(uid) {
        Some(name) => format!("user {name} (uid {uid})"),
        None => format!("uid {uid}"),
    }
}

/// The name `/etc/passwd` gives `uid`.
fn user_name(uid: u32) -> Option<String> {
    let passwd = std::fs::read_to_string("/etc/passwd").ok()?;
    passwd.lines().find_map(|line| {
        let mut fields = line.split(':');
        let name = fields.next()?;
        let id: u32 = fields.nth(1)?.parse().ok()?;
        (id == uid).then(|| name.to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_prefix_names_the_graph_and_the_user() {
        assert_eq!(file_prefix_for("simcell", 1000), "dg_simcell_u1000_");
        assert_eq!(file_prefix("simcell"), format!("dg_simcell_u{}_", euid()));
        assert_eq!(default_root(0), PathBuf::from("/tmp/dg-0"));
    }

    #[test]
    fn a_missing_root_is_made_owner_only_and_an_open_one_of_ours_is_narrowed() {
        let dir = tempfile::tempdir().unwrap();
        let fresh = dir.path().join("a/b");
        ensure_private_dir(&fresh, euid()).unwrap();
        let meta = std::fs::metadata(&fresh).unwrap();
        assert!(meta.is_dir());
        assert_eq!(meta.mode() & 0o777, 0o700);
        let open = dir.path().join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o755)).unwrap();
        ensure_private_dir(&open, euid()).unwrap();
        assert_eq!(std::fs::metadata(&open).unwrap().mode() & 0o777, 0o700);
    }

    #[test]
    fn a_root_that_is_a_link_a_file_or_another_users_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target");
        std::fs::create_dir(&target).unwrap();
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let file = dir.path().join("file");
        std::fs::write(&file, b"").unwrap();
        let message =
            |path: &Path, uid: u32| ensure_private_dir(path, uid).unwrap_err().to_string();
        assert!(
            message(&link, euid()).contains("is a symbolic link"),
            "{}",
            message(&link, euid())
        );
        assert!(message(&file, euid()).contains("is not a folder"));
        // The folder is this test's; asked for by a user with another uid, it is someone else's.
        let other = euid() + 1;
        let refused = message(&target, other);
        assert!(
            refused.contains(&format!(
                "belongs to {}, not to this user",
                describe_user(euid())
            )),
            "{refused}"
        );
        assert!(refused.contains(IPC_ROOT_ENV), "{refused}");
    }

    #[test]
    fn a_root_too_long_for_the_event_sockets_is_refused_with_the_lengths() {
        let prefix = file_prefix_for(&"p".repeat(32), 1000);
        check_socket_room(&default_root(1000), &prefix).unwrap();
        let long = PathBuf::from(format!("/run/user/1000/{}", "x".repeat(40)));
        let e = check_socket_room(&long, &prefix).unwrap_err().to_string();
        assert!(e.contains("up to 143 bytes"), "{e}");
        assert!(e.contains("more than the 107"), "{e}");
    }

    #[test]
    fn only_files_named_with_their_owners_uid_count_as_another_users_graph() {
        let dir = tempfile::tempdir().unwrap();
        let me = euid();
        let touch = |name: String| std::fs::write(dir.path().join(name), b"").unwrap();
        // Files of graph "p" as the real owner writes them, and look-alikes that are not.
        touch(format!("dg_p_u{me}_abc.data"));
        touch(format!("dg_p_u{}_abc.data", me + 7));
        touch(format!("dg_p_u5_u{me}_abc.data"));
        touch(format!("dg_px_u{me}_abc.data"));
        // Seen by this user, none is another's.
        assert!(other_owners(dir.path(), "p", me).is_empty());
        // Seen by a user with another uid, the first file is the real owner's graph.
        let seen = other_owners(dir.path(), "p", me + 1);
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![me]);
    }

    #[test]
    fn deftgrip_programs_are_told_from_others_by_their_file_name() {
        assert!(is_deftgrip_command(
            b"/opt/dg/bin/deftgrip-supervisor\0--graph\0g.toml\0"
        ));
        assert!(is_deftgrip_command(b"deftgrip\0run\0"));
        assert!(!is_deftgrip_command(b"/usr/bin/deftgrip-x/bash\0"));
        assert!(!is_deftgrip_command(b"/bin/sleep\0deftgrip\0"));
        assert!(!is_deftgrip_command(b""));
    }

    #[test]
    fn the_graph_of_a_supervisor_or_a_graph_member_is_its_graph_argument() {
        let dir = tempfile::tempdir().unwrap();
        let g = dir.path().join("g.toml");
        std::fs::write(&g, b"").unwrap();
        let g = std::fs::canonicalize(&g).unwrap();
        let cwd = g.parent().unwrap();
        assert_eq!(
            graph_file_in(
                b"/opt/bin/deftgrip-supervisor\0--graph\0g.toml\0",
                Some(cwd)
            ),
            Some(g.clone())
        );
        let member = format!("deftgrip-slip\0--graph={}\0--process\0slip\0", g.display());
        assert_eq!(graph_file_in(member.as_bytes(), None), Some(g.clone()));
        // Not a member of a graph: an observer, a binary without --process, another program.
        assert_eq!(
            graph_file_in(b"deftgrip\0top\0--graph\0g.toml\0", Some(cwd)),
            None
        );
        assert_eq!(
            graph_file_in(b"deftgrip-slip\0--graph\0g.toml\0", Some(cwd)),
            None
        );
        assert_eq!(
            graph_file_in(b"/bin/sh\0--graph\0g.toml\0--process\0x\0", Some(cwd)),
            None
        );
        // A relative path needs the working folder.
        assert_eq!(
            graph_file_in(b"deftgrip-supervisor\0--graph\0g.toml\0", None),
            None
        );
        assert_eq!(graph_file_of(std::process::id()), None);
    }

    #[test]
    fn open_folders_of_this_user_are_narrowed_and_links_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        let sub = root.join("services");
        std::fs::create_dir_all(&sub).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::fs::set_permissions(&sub, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(check_private_folders(&root).is_empty());
        for d in [&root, &sub] {
            assert_eq!(
                std::fs::metadata(d).unwrap().mode() & 0o777,
                0o700,
                "{}",
                d.display()
            );
        }
        let elsewhere = dir.path().join("elsewhere");
        std::fs::create_dir(&elsewhere).unwrap();
        std::os::unix::fs::symlink(&elsewhere, root.join("nodes")).unwrap();
        let problems = check_private_folders(&root);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(
            problems[0].contains("nodes: is a symbolic link"),
            "{problems:?}"
        );
    }

    #[test]
    fn root_has_a_home_for_the_user_config_file() {
        assert_eq!(home_of(0), Some(PathBuf::from("/root")));
        assert!(
            implicit_iceoryx2_configs()
                .iter()
                .all(|p| p.is_absolute() && p.is_file()),
            "{:?}",
            implicit_iceoryx2_configs()
        );
    }

    #[test]
    fn this_process_is_no_deftgrip_process_and_root_is_named() {
        let me = std::process::id();
        assert!(!deftgrip_pids_of(euid()).contains(&me));
        assert_eq!(describe_user(0), "user root (uid 0)");
    }
}
