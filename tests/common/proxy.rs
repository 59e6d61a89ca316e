//! A fault-injecting TCP proxy between Zenoh clients and their router, for the link-fault tests:
//! pass, delay every chunk, blackhole (hold everything, deliver it when the fault ends, as TCP
//! retransmission would), or cut every live connection.

use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    Pass,
    /// Every chunk is delivered this long after it arrived.
    Delay(Duration),
    /// Nothing is delivered until the fault changes; then all of it, in order.
    Blackhole,
}

pub struct FaultProxy {
    pub port: u16,
    fault: watch::Sender<Fault>,
    /// Bumped to close every connection open at that moment.
    cut: watch::Sender<u64>,
    pub accepted: Arc<Mutex<u64>>,
}

impl FaultProxy {
    /// Listens on a fresh loopback port and forwards to `upstream_port`.
    pub async fn start(upstream_port: u16) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let (fault, fault_rx) = watch::channel(Fault::Pass);
        let (cut, cut_rx) = watch::channel(0u64);
        let accepted = Arc::new(Mutex::new(0));
        let count = accepted.clone();
        tokio::spawn(async move {
            while let Ok((down, _)) = listener.accept().await {
                let Ok(up) = TcpStream::connect(("127.0.0.1", upstream_port)).await else { continue };
                *count.lock().unwrap() += 1;
                let _ = down.set_nodelay(true);
                let _ = up.set_nodelay(true);
                let (dr, dw) = down.into_split();
                let (ur, uw) = up.into_split();
                let generation = *cut_rx.borrow();
                for (r, w) in
                    [(Box::new(dr) as Box<dyn Read>, Box::new(uw) as Box<dyn Write>), (Box::new(ur), Box::new(dw))]
                {
                    tokio::spawn(pump(r, w, fault_rx.clone(), cut_rx.clone(), generation));
                }
            }
        });
        FaultProxy { port, fault, cut, accepted }
    }

    pub fn set(&self, f: Fault) {
        self.fault.send_replace(f);
    }

    /// Closes every connection open now (both sides see the link drop); new ones are accepted.
    pub fn cut(&self) {
        self.cut.send_modify(|g| *g += 1);
    }
}

trait Read: tokio::io::AsyncRead + Unpin + Send {}
impl<T: tokio::io::AsyncRead + Unpin + Send> Read for T {}
trait Write: tokio::io::AsyncWrite + Unpin + Send {}
impl<T: tokio::io::AsyncWrite + Unpin + Send> Write for T {}

/// One direction: a reader that timestamps chunks into a queue, a writer that releases them
/// as the current fault allows — order is kept whatever the fault does.
async fn pump(
    mut r: Box<dyn Read>,
    mut w: Box<dyn Write>,
    fault: watch::Receiver<Fault>,
    mut cut: watch::Receiver<u64>,
    generation: u64,
) {
    let (tx, mut rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let reader = async move {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match r.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if tx.send((Instant::now(), buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }
        }
    };
    let writer = async move {
        let mut fault = fault;
        while let Some((at, chunk)) = rx.recv().await {
            loop {
                let f = *fault.borrow_and_update();
                match f {
                    Fault::Pass => break,
                    Fault::Delay(d) => {
                        tokio::select! {
                            _ = tokio::time::sleep_until(at + d) => break,
                            _ = fault.changed() => {}
                        }
                    }
                    Fault::Blackhole => {
                        if fault.changed().await.is_err() {
                            return;
                        }
                    }
                }
            }
            if w.write_all(&chunk).await.is_err() {
                return;
            }
        }
    };
    let cut = async move {
        while *cut.borrow_and_update() == generation {
            if cut.changed().await.is_err() {
                std::future::pending::<()>().await;
            }
        }
    };
    // The first to end ends the connection: EOF, a write error, or a cut.
    tokio::select! {
        _ = async { tokio::join!(reader, writer) } => {}
        _ = cut => {}
    }
}
