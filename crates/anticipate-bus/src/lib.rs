//! The Zenoh side of anticipate: a session from the pipeline configuration, typed puts and
//! subscriptions of the wire messages, health and liveliness. Decoding errors are returned to
//! the caller (the stage adapter), which counts and reports them.

pub mod certs;

use anticipate_core::config::ZenohConfig;
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::WireMessage;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

pub use zenoh::sample::Sample as BusSample;
pub use zenoh::Session;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config key `{key}`: {reason}")]
    Config { key: String, reason: String },
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile { path: String, reason: String },
    #[error("zenoh config file {path}: key `{key}`: {reason}")]
    ConfigFileKey { path: String, key: String, reason: String },
    #[error("opening the zenoh session ({mode}, listen {listen:?}, connect {connect:?}): {reason}")]
    Open { mode: &'static str, listen: Vec<String>, connect: Vec<String>, reason: String },
    #[error("zenoh {op} on `{key}`: {reason}")]
    Op { op: &'static str, key: String, reason: String },
}

/// Builds the zenoh configuration: mode, explicit endpoints, multicast scouting as configured,
/// and the connect behaviour of `[zenoh]`: by default a client waits for its router instead of
/// failing (`connect/timeout_ms` -1) and never exits on a lost link; lost links are retried
/// every `connect_retry_init_ms` doubling up to `connect_retry_max_ms` (zenoh's own default tops
/// out at 4 s, which is most of a 10 s recovery budget).
///
/// With `config_file`, the file is the base (TLS, access control, timeouts) and the keys above
/// are set over it; a key of both is refused rather than silently overridden.
pub fn zenoh_config(cfg: &ZenohConfig) -> Result<zenoh::Config, BusError> {
    let mut c = match &cfg.config_file {
        Some(path) => from_file(path)?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BusError::Config { key: key.to_string(), reason: e.to_string() })
    };
    set(&mut c, "mode", format!("\"{}\"", cfg.mode.as_str()))?;
    set(&mut c, "listen/endpoints", json_list(&cfg.listen))?;
    set(&mut c, "connect/endpoints", json_list(&cfg.connect))?;
    set(&mut c, "scouting/multicast/enabled", cfg.multicast_scouting.to_string())?;
    set(&mut c, "connect/timeout_ms", cfg.connect_timeout_ms.to_string())?;
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    let retry = format!(
        "{{ period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2.0 }}",
        cfg.connect_retry_init_ms, cfg.connect_retry_max_ms
    );
    set(&mut c, "connect/retry", retry)?;
    // A forecast with its sampled futures is ~65 kB, one whole batch: zenoh's default of two
    // data batches per link means a tick of 30 people's forecasts waits on the link (each put
    // up to wait_before_drop, 1 ms) and at 60 is dropped. Sixteen (zenoh's maximum) holds a tick.
    set(&mut c, "transport/link/tx/queue/size/data", TX_DATA_BATCHES.to_string())?;
    Ok(c)
}

/// The zenoh keys `[zenoh]` owns, with the field of pipeline.toml that sets each.
const OWNED_KEYS: [(&str, &str); 6] = [
    ("mode", "zenoh.mode"),
    ("listen/endpoints", "zenoh.listen (router.listen for the router)"),
    ("connect/endpoints", "zenoh.connect (router.connect for the router)"),
    ("scouting/multicast/enabled", "zenoh.multicast_scouting"),
    ("connect/timeout_ms", "zenoh.connect_timeout_ms"),
    ("connect/retry", "zenoh.connect_retry_init_ms and connect_retry_max_ms"),
];

/// File-valued TLS keys: checked readable at start, so a missing certificate names its key
/// (zenoh itself reports it only when a link is opened, as "Unable to connect").
const TLS_FILE_KEYS: [&str; 5] = [
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
];

/// Reads a zenoh json5 file: syntax and unknown keys come from zenoh (with the path), keys
/// that pipeline.toml owns and unreadable certificate files are named here.
pub fn from_file(path: &std::path::Path) -> Result<zenoh::Config, BusError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| BusError::ConfigFile { path: shown.clone(), reason: format!("cannot read it: {e}") })?;
    let c = zenoh::Config::from_json5(&text)
        .map_err(|e| BusError::ConfigFile { path: shown.clone(), reason: e.to_string() })?;
    let default = zenoh::Config::default();
    for (key, field) in OWNED_KEYS {
        if c.get_json(key).ok() != default.get_json(key).ok() {
            return Err(BusError::ConfigFileKey {
                path: shown,
                key: key.to_string(),
                reason: format!("set by pipeline.toml's {field}; remove it from the file"),
            });
        }
    }
    for key in TLS_FILE_KEYS {
        let value = c.get_json(key).ok().and_then(|j| serde_json::from_str::<Option<String>>(&j).ok()).flatten();
        if let Some(file) = value {
            std::fs::File::open(&file).map_err(|e| BusError::ConfigFileKey {
                path: shown.clone(),
                key: key.to_string(),
                reason: format!("cannot read `{file}`: {e}"),
            })?;
        }
    }
    Ok(c)
}

/// Batches in each link's data queue (see `zenoh_config`).
pub const TX_DATA_BATCHES: usize = 16;

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

pub async fn open(cfg: &ZenohConfig) -> Result<Session, BusError> {
    let c = zenoh_config(cfg)?;
    if cfg.mode == anticipate_core::config::ZenohMode::Client && cfg.connect_timeout_ms != 0 {
        let wait = match cfg.connect_timeout_ms {
            -1 => "until one answers".to_string(),
            ms => format!("up to {ms} ms"),
        };
        tracing::info!("connecting to a router at {} (waiting {wait})", cfg.connect.join(", "));
    }
    zenoh::open(c).await.map_err(|e| BusError::Open {
        mode: cfg.mode.as_str(),
        listen: cfg.listen.clone(),
        connect: cfg.connect.clone(),
        reason: e.to_string(),
    })
}

/// A received sample, before decoding.
#[derive(Debug, Clone)]
pub struct Received {
    pub key: String,
    pub encoding: String,
    pub payload: Vec<u8>,
}

impl From<Sample> for Received {
    fn from(s: Sample) -> Self {
        Received {
            key: s.key_expr().as_str().to_string(),
            encoding: s.encoding().to_string(),
            payload: s.payload().to_bytes().into_owned(),
        }
    }
}

/// Subscription queue depth: a stage far behind this is overloaded, not slow.
pub const QUEUE: usize = 1024;

/// What zenoh hands a callback (a sample, a query), passed on to a bounded queue without ever
/// blocking zenoh. zenoh's own bounded channel handler blocks its receive thread when the queue
/// is full: every other subscription of the session stalls, the link backs up and the router
/// drops what it cannot send, where nobody counts it. Here a full queue drops the item and
/// counts it ([`Handoff::take_overflowed`]), so overload is a counted loss like any other.
/// Derefs to the queue's receiver; the zenoh handle `H` lives as long as it does.
pub struct Handoff<T, H> {
    rx: flume::Receiver<T>,
    overflowed: Arc<AtomicU64>,
    _handle: H,
}

impl<T, H> Handoff<T, H> {
    /// Items dropped because the queue was full since the last call.
    pub fn take_overflowed(&self) -> u64 {
        self.overflowed.swap(0, Ordering::Relaxed)
    }
}

impl<T, H> std::ops::Deref for Handoff<T, H> {
    type Target = flume::Receiver<T>;
    fn deref(&self) -> &Self::Target {
        &self.rx
    }
}

/// The queue, its drop counter, and the callback that feeds them.
fn handoff<T: Send + 'static>(
    capacity: usize,
) -> (flume::Receiver<T>, Arc<AtomicU64>, impl Fn(T) + Send + Sync + 'static) {
    let (tx, rx) = flume::bounded(capacity);
    let overflowed = Arc::new(AtomicU64::new(0));
    let count = overflowed.clone();
    let feed = move |item| {
        if let Err(flume::TrySendError::Full(_)) = tx.try_send(item) {
            count.fetch_add(1, Ordering::Relaxed);
        }
    };
    (rx, overflowed, feed)
}

/// A subscription's samples (see [`Handoff`]).
pub type Subscription = Handoff<Sample, zenoh::pubsub::Subscriber<()>>;

/// Queries to a stage's queryable (see [`Handoff`]); a query past a full queue goes unanswered
/// and is counted.
pub type Queries = Handoff<zenoh::query::Query, zenoh::query::Queryable<()>>;

/// Publishes a data message on its own key (`anticipate/<site>/<sensor>/<body>/<stream>`).
pub async fn put<M: WireMessage>(session: &Session, keys: &Keys, msg: &M) -> Result<(), BusError> {
    put_variant(session, keys, msg, None).await
}

/// Publishes a data message on its variant key (`…/<stream>/<variant>`; `None`: the live key).
pub async fn put_variant<M: WireMessage>(
    session: &Session,
    keys: &Keys,
    msg: &M,
    variant: Option<&str>,
) -> Result<(), BusError> {
    put_on(session, keys, msg, M::STREAM, variant).await
}

/// Publishes a data message on another stream than its own (predict's mean forecasts, on
/// `forecast_mean`), on the variant key when `variant` is given.
pub async fn put_on<M: WireMessage>(
    session: &Session,
    keys: &Keys,
    msg: &M,
    stream: Stream,
    variant: Option<&str>,
) -> Result<(), BusError> {
    let key = keys.data_variant(&msg.source(), stream, variant);
    put_raw(session, &key, msg.encode(), &M::encoding()).await
}

pub async fn put_raw(session: &Session, key: &str, payload: Vec<u8>, encoding: &str) -> Result<(), BusError> {
    session.put(key, payload).encoding(zenoh::bytes::Encoding::from(encoding)).await.map_err(|e| BusError::Op {
        op: "put",
        key: key.to_string(),
        reason: e.to_string(),
    })
}

/// Subscribes to one stream of every sensor and body of the site.
pub async fn subscribe_stream(session: &Session, keys: &Keys, stream: Stream) -> Result<Subscription, BusError> {
    subscribe(session, &keys.all(stream)).await
}

pub async fn subscribe(session: &Session, key_expr: &str) -> Result<Subscription, BusError> {
    let (rx, overflowed, feed) = handoff(QUEUE);
    let subscriber = session
        .declare_subscriber(key_expr.to_string())
        .callback(feed)
        .await
        .map_err(|e| BusError::Op { op: "subscribe", key: key_expr.to_string(), reason: e.to_string() })?;
    Ok(Handoff { rx, overflowed, _handle: subscriber })
}

pub async fn queryable(session: &Session, key: &str) -> Result<Queries, BusError> {
    let (rx, overflowed, feed) = handoff(64);
    let q = session.declare_queryable(key.to_string()).callback(feed).await.map_err(|e| BusError::Op {
        op: "declare queryable",
        key: key.to_string(),
        reason: e.to_string(),
    })?;
    Ok(Handoff { rx, overflowed, _handle: q })
}

/// Answers a query with a payload on `key`.
pub async fn reply(query: &zenoh::query::Query, key: &str, payload: Vec<u8>, encoding: &str) -> Result<(), BusError> {
    query
        .reply(key.to_string(), payload)
        .encoding(zenoh::bytes::Encoding::from(encoding))
        .await
        .map_err(|e| BusError::Op { op: "reply", key: key.to_string(), reason: e.to_string() })
}

/// Declares a liveliness token; it lives as long as the returned value (and the process).
pub async fn declare_liveliness(session: &Session, key: &str) -> Result<zenoh::liveliness::LivelinessToken, BusError> {
    session.liveliness().declare_token(key.to_string()).await.map_err(|e| BusError::Op {
        op: "liveliness token",
        key: key.to_string(),
        reason: e.to_string(),
    })
}

/// Subscribes to liveliness changes (tokens appearing and disappearing) under `key_expr`.
pub async fn subscribe_liveliness(
    session: &Session,
    key_expr: &str,
) -> Result<zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>, BusError> {
    session.liveliness().declare_subscriber(key_expr.to_string()).history(true).await.map_err(|e| BusError::Op {
        op: "liveliness subscribe",
        key: key_expr.to_string(),
        reason: e.to_string(),
    })
}

/// Whether a client session has a router right now. zenoh keeps a client running through a
/// lost router and retries by itself, but a put meanwhile returns Ok and goes nowhere: this says
/// so (one log line per change) so the adapter can count those puts instead of losing them
/// silently.
#[derive(Debug, Clone)]
pub struct RouterLink {
    up: Arc<AtomicBool>,
}

impl RouterLink {
    /// Peers and routers deliver to whoever is linked (and locally): nothing to watch.
    pub fn always() -> Self {
        Self { up: Arc::new(AtomicBool::new(true)) }
    }

    /// Polls the session's routers every `period` on the current tokio runtime until the
    /// session closes. `who` names the process in the log.
    pub fn watch(session: &Session, cfg: &ZenohConfig, who: &str, period: std::time::Duration) -> Self {
        if cfg.mode != anticipate_core::config::ZenohMode::Client {
            return Self::always();
        }
        let link = Self::always();
        let (up, s, who, endpoints) = (link.up.clone(), session.clone(), who.to_string(), cfg.connect.join(", "));
        tokio::spawn(async move {
            let mut lost_at: Option<std::time::Instant> = None;
            let mut linked: Option<String> = None;
            while !s.is_closed() {
                let router = s.info().routers_zid().await.next().map(|z| z.to_string());
                match (&router, &linked, lost_at) {
                    (None, _, None) => {
                        tracing::warn!(
                            "{who}: lost the router ({endpoints}); still running, retrying; puts are dropped and counted as undelivered until it is back"
                        );
                        lost_at = Some(std::time::Instant::now());
                    }
                    (Some(r), _, Some(t)) => {
                        tracing::info!("{who}: router link back after {:.1} s (router {r})", t.elapsed().as_secs_f64());
                        lost_at = None;
                    }
                    (Some(r), None, None) => tracing::info!("{who}: linked to router {r}"),
                    (Some(r), Some(old), None) if r != old => {
                        tracing::warn!("{who}: failed over from router {old} to router {r}")
                    }
                    _ => {}
                }
                if router.is_some() {
                    linked = router.clone();
                }
                up.store(router.is_some(), Ordering::Relaxed);
                tokio::time::sleep(period).await;
            }
        });
        link
    }

    pub fn is_up(&self) -> bool {
        self.up.load(Ordering::Relaxed)
    }
}

/// Wall clock, seconds since the UNIX epoch: the time base of every `stamp_s`.
pub fn now_s() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::config::ZenohMode;

    /// A real session (a peer on its own, which hears its own puts): a subscriber that is not
    /// read keeps its queue full, drops the rest and counts every one, and the session's other
    /// subscriptions keep receiving.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_queue_drops_and_counts_and_blocks_nothing() {
        let session = open(&ZenohConfig::new(ZenohMode::Peer, vec![], vec![])).await.unwrap();
        let slow = subscribe(&session, "t/slow").await.unwrap();
        let other = subscribe(&session, "t/other").await.unwrap();
        let extra = 300;
        for i in 0..QUEUE + extra {
            put_raw(&session, "t/slow", i.to_le_bytes().to_vec(), "").await.unwrap();
        }
        put_raw(&session, "t/other", b"still served".to_vec(), "").await.unwrap();
        let got = tokio::time::timeout(std::time::Duration::from_secs(10), other.recv_async()).await;
        assert!(got.is_ok(), "a full queue held up the session's other subscription");
        assert_eq!(slow.len(), QUEUE);
        assert_eq!(slow.take_overflowed(), extra as u64);
        assert_eq!(slow.take_overflowed(), 0, "a count is taken once");
        // The first QUEUE were kept, in order.
        let first = slow.try_recv().unwrap();
        assert_eq!(first.payload().to_bytes().as_ref(), &0usize.to_le_bytes());
        session.close().await.unwrap();
    }
}
