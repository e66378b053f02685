//! Who may publish to an input (DESIGN §5, `docs/security.md`): the publisher of every sample is
//! looked up in the service's publisher list, its process found from its iceoryx2 node id, and
//! the sample rejected as [`shm_types::RejectReason::Foreign`] unless that process belongs to
//! the graph.
//!
//! A graph is one supervisor and the processes it spawned, so belonging is a relation in the
//! process tree that a stranger cannot fake by naming itself: a graph process admits its own
//! process, its parent (the supervisor, or the test or tool that started it) and its siblings
//! (the other children of that parent); the supervisor admits itself and its children. Where
//! the graph names the producers of a topic, a sibling must also be one of them (its iceoryx2
//! node carries its process name): a graph process cannot speak on another's topic. A rogue
//! started from a shell, a stale process of an earlier run (its supervisor is gone, so it was
//! re-parented) and a second graph's process are none of these. An orphaned process (parent 1,
//! or a parent other than the one it started under) admits nobody but itself: its supervisor
//! is dead and the graph is ending.
//!
//! The verdict is kept per publisher id, so the lookup — a scan of the service's publisher
//! list and one read of `/proc/<pid>/stat` — runs once per new publisher, not per sample, and
//! allocates nothing: it may run inside a realtime step when a producer restarts.

use iceoryx2::identifiers::UniqueNodeId;

use crate::node::Ipc;

/// Whose samples an input takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Anyone's: observers and tools that only look (top, echo, the recorder, test probes).
    Any,
    /// The graph's: this process, its parent and its parent's other children.
    Graph,
    /// This process's children and itself: the supervisor's view of its graph.
    Children,
}

/// Publishers one input remembers (more than any service admits).
const CACHE: usize = 40;

#[derive(Debug, Clone, Copy, Default)]
struct Verdict {
    publisher: u128,
    /// The publisher's process, 0 when it is not known.
    pid: u32,
    admitted: bool,
}

/// The verdicts of one input.
#[derive(Debug)]
pub(crate) struct Gate {
    policy: Admission,
    /// The processes the graph lets publish on the topic (empty: any of the graph).
    producers: Vec<String>,
    /// The graph's iceoryx2 config, to read a publisher's node name.
    config: Option<iceoryx2::config::Config>,
    own_pid: u32,
    /// The parent this process started under.
    parent: u32,
    verdicts: [Verdict; CACHE],
    n: usize,
    next: usize,
}

impl Gate {
    pub(crate) fn new(policy: Admission) -> Self {
        Gate {
            policy,
            producers: Vec::new(),
            config: None,
            own_pid: std::process::id(),
            parent: parent_pid(),
            verdicts: [Verdict::default(); CACHE],
            n: 0,
            next: 0,
        }
    }

    /// Siblings must also be one of `producers` (process names), read from the node list of
    /// `config`'s graph.
    pub(crate) fn with_producers(
        mut self,
        producers: Vec<String>,
        config: iceoryx2::config::Config,
    ) -> Self {
        self.producers = producers;
        self.config = Some(config);
        self
    }

    /// The publishing process when `publisher` may publish here, `None` when it may not.
    /// `node_of` finds the process and node of a publisher id not seen before (`None`: not
    /// listed).
    pub(crate) fn admit(
        &mut self,
        publisher: u128,
        node_of: impl FnOnce(u128) -> Option<(u32, Option<UniqueNodeId>)>,
    ) -> Option<u32> {
        if let Some(v) = self.verdicts[..self.n]
            .iter()
            .find(|v| v.publisher == publisher)
        {
            return v.admitted.then_some(v.pid);
        }
        if self.policy == Admission::Any {
            // Remember that it was seen; the process is looked up only when someone asks.
            self.remember(Verdict {
                publisher,
                pid: 0,
                admitted: true,
            });
            return Some(0);
        }
        // A publisher that left the list between its send and this receive is not cached:
        // it may be a real producer that just restarted, and it cannot send again anyway.
        let (pid, node) = node_of(publisher)?;
        let admitted = self.belongs(pid) && self.may_produce(pid, node);
        self.remember(Verdict {
            publisher,
            pid,
            admitted,
        });
        admitted.then_some(pid)
    }

    fn remember(&mut self, v: Verdict) {
        if self.n < CACHE {
            self.verdicts[self.n] = v;
            self.n += 1;
        } else {
            self.verdicts[self.next] = v;
            self.next = (self.next + 1) % CACHE;
        }
    }

    /// Whether the publisher's node is one of the topic's producers: always for this process and
    /// its parent (the supervisor's orders), and when the graph names none.
    fn may_produce(&self, pid: u32, node: Option<UniqueNodeId>) -> bool {
        if self.producers.is_empty() || pid == self.own_pid || pid == parent_pid() {
            return true;
        }
        let (Some(config), Some(node)) = (&self.config, node) else {
            return false;
        };
        let mut name = None;
        let _ = iceoryx2::node::Node::<Ipc>::list(config, |state| {
            if let iceoryx2::node::NodeState::Alive(v) = &state {
                use iceoryx2::node::NodeView;
                if *v.id() == node {
                    name = v.details().as_ref().map(|d| d.name().to_string());
                    return iceoryx2::prelude::CallbackProgression::Stop;
                }
            }
            iceoryx2::prelude::CallbackProgression::Continue
        });
        name.is_some_and(|n| self.producers.contains(&n))
    }

    /// Whether process `pid` belongs to this process's graph under the policy.
    pub(crate) fn belongs(&self, pid: u32) -> bool {
        if pid == self.own_pid {
            return true;
        }
        match self.policy {
            Admission::Any => true,
            Admission::Children => parent_of(pid) == Some(self.own_pid),
            Admission::Graph => {
                // Orphaned: the supervisor is gone, nobody else speaks for the graph.
                let parent = parent_pid();
                if parent <= 1 || parent != self.parent {
                    return false;
                }
                pid == parent || parent_of(pid) == Some(parent)
            }
        }
    }
}

fn parent_pid() -> u32 {
    // SAFETY: getppid has no preconditions and cannot fail.
    unsafe { libc::getppid() as u32 }
}

/// The parent of process `pid` from `/proc/<pid>/stat`, without allocating; `None` when the
/// process is gone or the file cannot be read.
pub fn parent_of(pid: u32) -> Option<u32> {
    let mut path = [0u8; 32];
    let prefix = b"/proc/";
    path[..prefix.len()].copy_from_slice(prefix);
    let mut at = prefix.len() + write_decimal(&mut path[prefix.len()..], pid);
    path[at..at + 5].copy_from_slice(b"/stat");
    at += 5;
    path[at] = 0;
    let mut buf = [0u8; 512];
    // SAFETY: `path` is NUL-terminated; `buf` is a valid writable buffer of its length; the
    // descriptor is closed on every path.
    let n = unsafe {
        let fd = libc::open(path.as_ptr().cast(), libc::O_RDONLY | libc::O_CLOEXEC);
        if fd < 0 {
            return None;
        }
        let n = libc::read(fd, buf.as_mut_ptr().cast(), buf.len());
        libc::close(fd);
        n
    };
    if n <= 0 {
        return None;
    }
    parse_stat_parent(&buf[..n as usize])
}

/// The 4th field of a `/proc/<pid>/stat` line: after the command name in parentheses (which
/// may itself hold spaces and parentheses, so the last `)` ends it) come the state and the
/// parent's pid.
fn parse_stat_parent(stat: &[u8]) -> Option<u32> {
    let close = stat.iter().rposition(|&b| b == b')')?;
    let mut fields = stat[close + 1..]
        .split(|&b| b == b' ')
        .filter(|f| !f.is_empty());
    let _state = fields.next()?;
    let ppid = fields.next()?;
    let mut v: u32 = 0;
    for &d in ppid {
        if !d.is_ascii_digit() {
            return None;
        }
        v = v.checked_mul(10)?.checked_add(u32::from(d - b'0'))?;
    }
    Some(v)
}

fn write_decimal(out: &mut [u8], mut v: u32) -> usize {
    let mut digits = [0u8; 10];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for i in 0..n {
        out[i] = digits[n - 1 - i];
    }
    n
}

/// The process and node of the publisher `publisher` of a publish-subscribe service, from its
/// publisher list; `None` when it is no longer listed.
pub(crate) fn publisher_node(
    config: &iceoryx2::service::dynamic_config::publish_subscribe::DynamicConfig<
        <Ipc as iceoryx2::service::Service>::Bag,
    >,
    publisher: u128,
) -> Option<(u32, Option<UniqueNodeId>)> {
    use iceoryx2::prelude::CallbackProgression;
    let mut pid = None;
    config.list_publishers(|d| {
        if d.publisher_id.value() == publisher {
            pid = d
                .node_id
                .pid::<Ipc>()
                .ok()
                .map(|p| (p.value() as u32, Some(d.node_id)));
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    pid
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parent_is_read_from_a_stat_line_whose_name_holds_spaces_and_parentheses() {
        assert_eq!(
            parse_stat_parent(b"4242 (a (b) c) S 17 4242 4242 0 -1 4194560"),
            Some(17)
        );
        assert_eq!(parse_stat_parent(b"1 (init) S 0 1 1"), Some(0));
        assert_eq!(parse_stat_parent(b"garbage"), None);
        assert_eq!(parse_stat_parent(b"1 (x) S 99999999999 1"), None);
    }

    #[test]
    fn this_process_has_its_real_parent() {
        assert_eq!(parent_of(std::process::id()), Some(parent_pid()));
        assert_eq!(parent_of(u32::MAX), None);
    }

    #[test]
    fn a_graph_input_admits_itself_its_parent_and_its_siblings_and_nobody_else() {
        let gate = Gate::new(Admission::Graph);
        let me = std::process::id();
        assert!(gate.belongs(me));
        assert!(gate.belongs(parent_pid()));
        let mut sibling = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        // A child of mine is not a sibling: it is not of my parent's graph.
        assert!(!gate.belongs(sibling.id()));
        // The process that started my parent is not of the graph either.
        if let Some(grand) = parent_of(parent_pid()).filter(|&g| g > 1) {
            assert!(!gate.belongs(grand));
        }
        let children = Gate::new(Admission::Children);
        assert!(children.belongs(sibling.id()));
        assert!(children.belongs(me));
        assert!(!children.belongs(parent_pid()));
        sibling.kill().unwrap();
        sibling.wait().unwrap();
        assert!(!children.belongs(sibling.id()), "a reaped child is gone");
    }

    #[test]
    fn a_verdict_is_looked_up_once_per_publisher() {
        let mut gate = Gate::new(Admission::Children);
        let mut lookups = 0;
        let me = std::process::id();
        let mut node_of = |_| {
            lookups += 1;
            Some((1, None)) // init: never a child of this test
        };
        assert_eq!(gate.admit(7, &mut node_of), None);
        assert_eq!(gate.admit(7, &mut node_of), None);
        assert_eq!(gate.admit(8, |_| Some((me, None))), Some(me));
        assert_eq!(gate.admit(8, |_| panic!("cached")), Some(me));
        assert_eq!(lookups, 1);
        // Unlisted publishers are refused and asked again next time.
        assert_eq!(gate.admit(9, |_| None), None);
        assert_eq!(gate.admit(9, |_| Some((me, None))), Some(me));
    }
}
