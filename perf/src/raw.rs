//! The machine's own limit for a two-process hop, measured beside iceoryx2 in the same run: one
//! page of shared memory (a file under `/dev/shm`, mapped by both processes) holding a ping and
//! a pong line, each a sequence word and a stamp on its own cache line, and nothing else — no
//! service, no checks, no CRC.
//!
//! - **Wake-up limit**: the writer stores the stamp and the sequence, then `FUTEX_WAKE`s the
//!   word; the reader sleeps in `FUTEX_WAIT` on it (futex(2), shared, not private: the page is
//!   mapped by two processes). A futex is the thinnest wake-up the kernel offers between
//!   processes: one syscall on each side, the scheduler's wake-up of a sleeping task between.
//! - **Polling limit**: the same page, the reader spinning on the sequence word — one cache line
//!   moving between two CPUs.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use anyhow::{Context, Result, bail};

/// One direction: the sequence word the reader waits on and the stamp beside it.
#[derive(Debug)]
#[repr(C, align(64))]
pub struct Line {
    seq: AtomicU32,
    stamp_ns: AtomicU64,
}

/// The shared page: ping (main → peer) and pong (peer → main), a cache line each.
#[repr(C)]
struct Page {
    ping: Line,
    pong: Line,
}

const PAGE_BYTES: usize = 4096;
const _: () = assert!(size_of::<Page>() <= PAGE_BYTES);

/// The shared page, mapped.
#[derive(Debug)]
pub struct RawLink {
    page: *const Page,
    path: PathBuf,
    owner: bool,
    _file: File,
}

// SAFETY: the mapping is only reached through atomics, from any thread.
unsafe impl Send for RawLink {}
// SAFETY: as above: shared references hand out only atomics.
unsafe impl Sync for RawLink {}

impl RawLink {
    /// Creates the page at `path` (the main process; removed when dropped).
    pub fn create(path: &Path) -> Result<RawLink> {
        let _ = std::fs::remove_file(path);
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("creating {}", path.display()))?;
        file.set_len(PAGE_BYTES as u64)?;
        RawLink::map(file, path, true)
    }

    /// Maps the page the main process created at `path` (the peer).
    pub fn open(path: &Path) -> Result<RawLink> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        RawLink::map(file, path, false)
    }

    fn map(file: File, path: &Path, owner: bool) -> Result<RawLink> {
        // SAFETY: a shared mapping of a file of PAGE_BYTES that outlives the mapping (kept in
        // `_file`, unmapped in Drop); its contents are only touched through atomics.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                PAGE_BYTES,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if p == libc::MAP_FAILED {
            bail!(
                "mmap of {}: {}",
                path.display(),
                std::io::Error::last_os_error()
            );
        }
        Ok(RawLink {
            page: p.cast(),
            path: path.to_path_buf(),
            owner,
            _file: file,
        })
    }

    fn page(&self) -> &Page {
        // SAFETY: mapped for the life of self, zero-initialised by ftruncate, all-atomic.
        unsafe { &*self.page }
    }

    /// Main → peer.
    pub fn ping(&self) -> &Line {
        &self.page().ping
    }

    /// Peer → main.
    pub fn pong(&self) -> &Line {
        &self.page().pong
    }
}

impl Drop for RawLink {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `map`, not used after this.
        unsafe {
            libc::munmap(self.page as *mut libc::c_void, PAGE_BYTES);
        }
        if self.owner {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Line {
    /// Publishes `seq` with `stamp_ns`; with `wake`, wakes a reader sleeping on the word.
    pub fn send(&self, seq: u32, stamp_ns: u64, wake: bool) {
        self.stamp_ns.store(stamp_ns, Ordering::Relaxed);
        self.seq.store(seq, Ordering::Release);
        if wake {
            // SAFETY: futex(2) on a word of a shared mapping; FUTEX_WAKE only reads the address.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    self.seq.as_ptr(),
                    libc::FUTEX_WAKE,
                    1,
                    std::ptr::null::<libc::timespec>(),
                );
            }
        }
    }

    /// Waits until the sequence is no longer `last` — spinning, or sleeping in `FUTEX_WAIT` —
    /// and returns the new sequence and its stamp.
    pub fn receive(&self, last: u32, spin: bool) -> (u32, u64) {
        loop {
            let seq = self.seq.load(Ordering::Acquire);
            if seq != last {
                return (seq, self.stamp_ns.load(Ordering::Relaxed));
            }
            if spin {
                std::hint::spin_loop();
            } else {
                // SAFETY: futex(2) on a word of a shared mapping; returns at once when the word
                // is no longer `last` (EAGAIN), on a wake, or on a signal: the loop re-checks.
                unsafe {
                    libc::syscall(
                        libc::SYS_futex,
                        self.seq.as_ptr(),
                        libc::FUTEX_WAIT,
                        last,
                        std::ptr::null::<libc::timespec>(),
                    );
                }
            }
        }
    }
}

/// The page's path for an isolation prefix.
pub fn path_for(prefix: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/deftgrip-bench-raw-{prefix}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ping_sent_on_one_mapping_is_received_on_another_by_futex_and_by_spinning() {
        let path = std::env::temp_dir().join(format!("deftgrip-raw-test-{}", std::process::id()));
        let main = RawLink::create(&path).unwrap();
        let peer = RawLink::open(&path).unwrap();
        for (spin, base) in [(false, 0u32), (true, 100)] {
            let echo = std::thread::scope(|s| {
                let t = s.spawn(|| {
                    let mut last = base;
                    for _ in 0..100 {
                        let (seq, stamp) = peer.ping().receive(last, spin);
                        last = seq;
                        peer.pong().send(seq, stamp + 1, !spin);
                    }
                    last
                });
                let mut last = base;
                for k in 1..=100u32 {
                    let seq = base + k;
                    main.ping().send(seq, u64::from(k) * 10, !spin);
                    let (back, stamp) = main.pong().receive(last, spin);
                    assert_eq!((back, stamp), (seq, u64::from(k) * 10 + 1));
                    last = back;
                }
                t.join().unwrap()
            });
            assert_eq!(echo, base + 100);
        }
        drop(peer);
        drop(main);
        assert!(!path.exists(), "the page was not removed");
    }
}
