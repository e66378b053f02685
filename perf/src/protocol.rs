//! The control line protocol between `deftgrip-bench` and its peer process, over the peer's
//! standard input (commands) and standard output (`ready`, `done`, `error …`). Control lines
//! only frame each round; the measured traffic goes over iceoryx2, the Unix socket, the raw
//! page or zenoh.

use std::fmt;

/// One round the peer runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Echo `n` pings on `smoke/pong`, busy-polling `smoke/ping`.
    MsgPoll {
        /// Messages.
        n: u64,
    },
    /// Echo `n` pings, sleeping in a WaitSet on the ping listener between them.
    MsgWake {
        /// Messages.
        n: u64,
    },
    /// Echo `n` pings over the Unix socket, blocking reads.
    MsgUds {
        /// Messages.
        n: u64,
    },
    /// Receive `n` frames of `len` bytes on `camera/frame` (busy-polling), ack each on
    /// `smoke/pong`.
    FrameLoan {
        /// Payload bytes.
        len: usize,
        /// Frames.
        n: u64,
    },
    /// Receive `n` frames of `len` bytes over the Unix socket (non-blocking reads, spinning),
    /// ack each on `smoke/pong`.
    FrameUds {
        /// Payload bytes.
        len: usize,
        /// Frames.
        n: u64,
    },
    /// Echo `n` pings on the raw shared page, sleeping in `FUTEX_WAIT` between them
    /// ([`crate::raw`]: the machine's wake-up limit).
    RawWake {
        /// Messages.
        n: u64,
    },
    /// Echo `n` pings on the raw shared page, spinning on its cache line (the polling limit).
    RawPoll {
        /// Messages.
        n: u64,
    },
    /// Echo `n` pings over zenoh (TCP on loopback, [`crate::zlink`]), blocking receives.
    MsgZenoh {
        /// Messages.
        n: u64,
    },
    /// Switch to SCHED_FIFO at `priority`, or to SCHED_OTHER with 0; answers `done` only when
    /// granted.
    Policy {
        /// SCHED_FIFO priority 1–99, or 0.
        priority: u32,
    },
    /// Leave.
    Quit,
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Command::MsgPoll { n } => write!(f, "msg-poll {n}"),
            Command::MsgWake { n } => write!(f, "msg-wake {n}"),
            Command::MsgUds { n } => write!(f, "msg-uds {n}"),
            Command::FrameLoan { len, n } => write!(f, "frame-loan {len} {n}"),
            Command::FrameUds { len, n } => write!(f, "frame-uds {len} {n}"),
            Command::RawWake { n } => write!(f, "raw-wake {n}"),
            Command::RawPoll { n } => write!(f, "raw-poll {n}"),
            Command::MsgZenoh { n } => write!(f, "msg-zenoh {n}"),
            Command::Policy { priority } => write!(f, "policy {priority}"),
            Command::Quit => write!(f, "quit"),
        }
    }
}

impl Command {
    /// Parses one control line.
    pub fn parse(line: &str) -> Result<Command, String> {
        let words: Vec<&str> = line.split_whitespace().collect();
        let num = |i: usize| -> Result<u64, String> {
            words
                .get(i)
                .ok_or_else(|| format!("\"{line}\": missing number {i}"))?
                .parse()
                .map_err(|_| format!("\"{line}\": \"{}\" is not a number", words[i]))
        };
        let expect = |n: usize| {
            if words.len() == n {
                Ok(())
            } else {
                Err(format!("\"{line}\": expected {} arguments", n - 1))
            }
        };
        match words.first().copied() {
            Some("msg-poll") => expect(2).and(Ok(Command::MsgPoll { n: num(1)? })),
            Some("msg-wake") => expect(2).and(Ok(Command::MsgWake { n: num(1)? })),
            Some("msg-uds") => expect(2).and(Ok(Command::MsgUds { n: num(1)? })),
            Some("frame-loan") => expect(3).and(Ok(Command::FrameLoan {
                len: num(1)? as usize,
                n: num(2)?,
            })),
            Some("frame-uds") => expect(3).and(Ok(Command::FrameUds {
                len: num(1)? as usize,
                n: num(2)?,
            })),
            Some("raw-wake") => expect(2).and(Ok(Command::RawWake { n: num(1)? })),
            Some("raw-poll") => expect(2).and(Ok(Command::RawPoll { n: num(1)? })),
            Some("msg-zenoh") => expect(2).and(Ok(Command::MsgZenoh { n: num(1)? })),
            Some("policy") => expect(2).and(Ok(Command::Policy {
                priority: num(1)? as u32,
            })),
            Some("quit") => expect(1).and(Ok(Command::Quit)),
            _ => Err(format!(
                "unknown command \"{line}\" (accepted: msg-poll N, msg-wake N, msg-uds N, raw-wake N, raw-poll N, msg-zenoh N, policy PRIORITY, frame-loan LEN N, frame-uds LEN N, quit)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_command_reads_back_what_was_written() {
        for c in [
            Command::MsgPoll { n: 1_000_000 },
            Command::MsgWake { n: 7 },
            Command::MsgUds { n: 3 },
            Command::FrameLoan {
                len: 3_932_160,
                n: 50,
            },
            Command::FrameUds { len: 65_536, n: 2 },
            Command::RawWake { n: 9 },
            Command::RawPoll { n: 11 },
            Command::MsgZenoh { n: 13 },
            Command::Policy { priority: 84 },
            Command::Policy { priority: 0 },
            Command::Quit,
        ] {
            assert_eq!(Command::parse(&c.to_string()), Ok(c));
        }
    }

    #[test]
    fn malformed_lines_are_refused_with_the_reason() {
        assert!(
            Command::parse("msg-poll")
                .unwrap_err()
                .contains("missing number")
        );
        assert!(
            Command::parse("msg-poll x")
                .unwrap_err()
                .contains("not a number")
        );
        assert!(
            Command::parse("frame-loan 5 6 7")
                .unwrap_err()
                .contains("expected 2 arguments")
        );
        assert!(Command::parse("dance").unwrap_err().contains("accepted"));
    }
}
