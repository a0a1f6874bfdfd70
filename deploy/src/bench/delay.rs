//! A TCP forwarder that delays every byte by a fixed time in each direction: added link
//! delay where the kernel has no `netem` (the across-hosts tests and benchmarks). Each
//! connection accepted on the listening address is joined to a new connection to the
//! target; a reader thread per direction stamps what it reads, a writer thread sends it
//! when its time comes, so the delay holds at any rate the link carries.

use anyhow::{Context, Result};
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Forwards connections to `listen` to `target`, `delay` later each way, until killed.
pub fn run(listen: &str, target: &str, delay: Duration) -> Result<()> {
    let listener =
        TcpListener::bind(listen).with_context(|| format!("cannot listen on {listen}"))?;
    eprintln!("armrl: delaying {listen} -> {target} by {delay:?} each way");
    for conn in listener.incoming() {
        let Ok(inbound) = conn else { continue };
        let Ok(outbound) = TcpStream::connect(target) else {
            eprintln!("armrl: cannot connect to {target}; connection dropped");
            continue;
        };
        for s in [&inbound, &outbound] {
            let _ = s.set_nodelay(true);
        }
        let (a, b) = (inbound.try_clone()?, outbound.try_clone()?);
        std::thread::spawn(move || pipe(inbound, outbound, delay));
        std::thread::spawn(move || pipe(b, a, delay));
    }
    Ok(())
}

/// Copies `from` to `to`, each chunk `delay` after it was read.
fn pipe(mut from: TcpStream, mut to: TcpStream, delay: Duration) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let writer = std::thread::spawn(move || {
        for (due, chunk) in rx {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            if to.write_all(&chunk).is_err() {
                break;
            }
        }
        let _ = to.shutdown(Shutdown::Write);
    });
    let mut buf = vec![0u8; 64 << 10];
    while let Ok(n) = from.read(&mut buf) {
        if n == 0
            || tx
                .send((Instant::now() + delay, buf[..n].to_vec()))
                .is_err()
        {
            break;
        }
    }
    drop(tx);
    let _ = writer.join();
    let _ = from.shutdown(Shutdown::Read);
}
