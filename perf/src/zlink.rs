//! The zenoh peer of section 1: what a user would pick instead of shared memory to move a
//! tactile sample between two processes — zenoh 1.x over TCP on loopback, the transport a
//! deftgrip station uses. The main process is a peer listening on `tcp/127.0.0.1:<port>`, the
//! benchmark's peer process a peer connecting to it (no router, no scouting). Each side
//! publishes on one key and reads the other through a subscriber's FIFO channel, blocking:
//! zenoh's own receive threads wake it, as they wake the station tools. Publishers are
//! `express` (sent at once, not batched) with `CongestionControl::Block`, as the bridge's.

use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

/// One end of the zenoh ping-pong.
pub struct ZenohLink {
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    // Last, so the publisher and subscriber are undeclared before the session closes.
    _session: zenoh::Session,
}

impl std::fmt::Debug for ZenohLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohLink")
            .field("publisher", &self.publisher.key_expr().as_str())
            .field("subscriber", &self.subscriber.key_expr().as_str())
            .finish_non_exhaustive()
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago, for a zenoh endpoint.
pub fn free_tcp_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| anyhow!("no free TCP port on 127.0.0.1: {e}"))?
        .port())
}

/// The key a side publishes on: `deftgrip-bench/<prefix>/<what>`.
fn key(prefix: &str, what: &str) -> String {
    format!("deftgrip-bench/{prefix}/{what}")
}

impl ZenohLink {
    /// The main process's end: listens on `endpoint`, publishes pings, reads pongs.
    pub fn main(prefix: &str, endpoint: &str) -> Result<ZenohLink> {
        ZenohLink::open(prefix, endpoint, true, "ping", "pong")
    }

    /// The peer's end: connects to `endpoint`, reads pings, publishes pongs.
    pub fn peer(prefix: &str, endpoint: &str) -> Result<ZenohLink> {
        ZenohLink::open(prefix, endpoint, false, "pong", "ping")
    }

    fn open(prefix: &str, endpoint: &str, listen: bool, out: &str, inp: &str) -> Result<ZenohLink> {
        let endpoints = [endpoint.to_string()];
        let (listen, connect): (&[String], &[String]) = if listen {
            (&endpoints, &[])
        } else {
            (&[], &endpoints)
        };
        let config = bridge::session::config(&bridge::session::Options {
            mode: bridge::Mode::Peer,
            connect,
            listen,
            scouting: false,
            file: None,
        })
        .map_err(|e| anyhow!(e))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow!("zenoh session on {endpoint}: {e}"))?;
        let publisher = session
            .declare_publisher(key(prefix, out))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher {}: {e}", key(prefix, out)))?;
        let subscriber = session
            .declare_subscriber(key(prefix, inp))
            .wait()
            .map_err(|e| anyhow!("zenoh subscriber {}: {e}", key(prefix, inp)))?;
        Ok(ZenohLink {
            publisher,
            subscriber,
            _session: session,
        })
    }

    /// Publishes `bytes`.
    pub fn send(&self, bytes: &[u8]) -> Result<()> {
        self.publisher
            .put(bytes.to_vec())
            .wait()
            .map_err(|e| anyhow!("zenoh put on {}: {e}", self.publisher.key_expr()))
    }

    /// Waits for the next sample, at most `timeout`, into `out` (which must be its exact size).
    pub fn receive(&self, out: &mut [u8], timeout: Duration) -> Result<()> {
        let sample = self
            .subscriber
            .recv_timeout(timeout)
            .map_err(|e| anyhow!("zenoh subscriber {}: {e}", self.subscriber.key_expr()))?
            .ok_or_else(|| {
                anyhow!(
                    "nothing on {} within {} s",
                    self.subscriber.key_expr(),
                    timeout.as_secs()
                )
            })?;
        let payload = sample.payload().to_bytes();
        if payload.len() != out.len() {
            bail!(
                "{}: {} bytes, expected {}",
                sample.key_expr(),
                payload.len(),
                out.len()
            );
        }
        out.copy_from_slice(&payload);
        Ok(())
    }

    /// Whether the other end's subscriber is matched (its pings or pongs would reach it).
    pub fn matched(&self) -> bool {
        self.publisher
            .matching_status()
            .wait()
            .is_ok_and(|s| s.matching())
    }
}
