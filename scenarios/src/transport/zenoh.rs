//! The Zenoh transport: one Zenoh peer session per role process, over TCP or unix sockets
//! (the `zenoh` feature).
//!
//! Synchronous throughout (`zenoh::Wait`): every subscriber's and queryable's callback
//! forwards what arrives into one channel, the only receive path, which
//! [`Transport::recv_timeout`] waits on. Keys go out as `wm/<run id>/<key>`, so two runs
//! sharing a network never hear each other.

use std::collections::HashMap;
use std::fmt;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, Query};

use super::key::check_key;
use super::{QueryId, Received, Result, Transport, TransportError};

/// How a [`ZenohTransport`] joins the network of its run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ZenohOptions {
    /// The run's id: one key chunk (no `/`, no wildcard), the namespace `wm/<run id>/`.
    pub run_id: String,
    /// Zenoh endpoints to listen on (`tcp/127.0.0.1:7447`, `unixsock-stream//tmp/wm.sock`);
    /// none is none (Zenoh's default of every interface on a random port is not used).
    pub listen: Vec<String>,
    /// Zenoh endpoints of peers to connect to. Connecting retries in the background until
    /// the peer listens, so the order in which processes start does not matter.
    pub connect: Vec<String>,
    /// Find peers on the local network by UDP multicast (off by default: a run's peers are
    /// the endpoints it is given).
    pub multicast_scouting: bool,
    /// At most how long opening waits for the peers in `connect` (and, when on, the scouted
    /// ones) and their declarations; Zenoh's default (500 ms) when `None`.
    pub scouting_delay_ms: Option<u64>,
}

impl ZenohOptions {
    /// Options for the run `run_id`: no endpoint, no multicast scouting, the default delay.
    #[must_use]
    pub fn new(run_id: impl Into<String>) -> Self {
        Self {
            run_id: run_id.into(),
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            scouting_delay_ms: None,
        }
    }
}

/// What the callbacks forward to the receive path.
enum Incoming {
    Put { key: String, payload: Vec<u8> },
    Query { key: String, query: Query },
}

/// A [`Transport`] over a Zenoh peer session.
pub struct ZenohTransport {
    session: zenoh::Session,
    /// `wm/<run id>/`.
    prefix: String,
    /// Kept so the channel never disconnects while the transport lives.
    sender: mpsc::Sender<Incoming>,
    receiver: mpsc::Receiver<Incoming>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    queryables: Vec<zenoh::query::Queryable<()>>,
    pending: HashMap<u64, Query>,
    next_query: u64,
}

impl fmt::Debug for ZenohTransport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ZenohTransport")
            .field("prefix", &self.prefix)
            .field("subscribers", &self.subscribers.len())
            .field("queryables", &self.queryables.len())
            .field("pending_queries", &self.pending.len())
            .finish_non_exhaustive()
    }
}

fn zenoh_config(options: &ZenohOptions) -> std::result::Result<zenoh::Config, String> {
    let mut config = zenoh::Config::default();
    let mut insert = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|error| format!("{key} = {value}: {error}"))
    };
    let list = |endpoints: &[String]| serde_json::Value::from(endpoints.to_vec()).to_string();
    insert("mode", "\"peer\"".to_owned())?;
    insert("listen/endpoints", list(&options.listen))?;
    insert("connect/endpoints", list(&options.connect))?;
    insert(
        "scouting/multicast/enabled",
        options.multicast_scouting.to_string(),
    )?;
    if let Some(delay_ms) = options.scouting_delay_ms {
        insert("scouting/delay", delay_ms.to_string())?;
    }
    Ok(config)
}

impl ZenohTransport {
    /// Opens a peer session for the run `options.run_id`, listening and connecting as told.
    ///
    /// # Errors
    /// [`TransportError::Open`] naming the endpoints: a bad run id or endpoint, an address
    /// in use, or Zenoh refusing the configuration.
    pub fn open(options: &ZenohOptions) -> Result<Self> {
        let endpoints = || {
            format!(
                "run `{}`, listen {:?}, connect {:?}",
                options.run_id, options.listen, options.connect
            )
        };
        let open_error = |reason: String| TransportError::Open {
            endpoint: endpoints(),
            reason,
        };
        if options.run_id.contains('/') {
            return Err(open_error("the run id must be one key chunk".to_owned()));
        }
        check_key(&options.run_id, false).map_err(|error| open_error(error.to_string()))?;
        let config = zenoh_config(options).map_err(open_error)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|error| open_error(error.to_string()))?;
        let (sender, receiver) = mpsc::channel();
        Ok(Self {
            session,
            prefix: format!("wm/{}/", options.run_id),
            sender,
            receiver,
            subscribers: Vec::new(),
            queryables: Vec::new(),
            pending: HashMap::new(),
            next_query: 0,
        })
    }

    /// How many Zenoh peers this session is connected to now.
    #[must_use]
    pub fn peer_count(&self) -> usize {
        self.session.info().peers_zid().wait().count()
    }

    fn full_key(&self, key: &str, wildcards: bool) -> Result<String> {
        check_key(key, wildcards)?;
        Ok(format!("{}{key}", self.prefix))
    }
}

fn io_error(operation: &'static str, key: &str) -> impl FnOnce(zenoh::Error) -> TransportError {
    let key = key.to_owned();
    move |error| TransportError::Io {
        operation,
        key,
        reason: error.to_string(),
    }
}

impl Transport for ZenohTransport {
    fn put(&mut self, key: &str, payload: &[u8]) -> Result<()> {
        let full = self.full_key(key, false)?;
        // Block rather than drop under congestion: a lock-step run must lose nothing (the
        // receiving side never lags, its callbacks only queue).
        self.session
            .put(full, payload)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(io_error("put", key))
    }

    fn subscribe(&mut self, key_expr: &str) -> Result<()> {
        let full = self.full_key(key_expr, true)?;
        let sender = self.sender.clone();
        let prefix = self.prefix.clone();
        let subscriber = self
            .session
            .declare_subscriber(full)
            .callback(move |sample| {
                if let Some(key) = sample.key_expr().as_str().strip_prefix(&prefix) {
                    // A send fails only once the transport is gone: nobody to tell.
                    let _ = sender.send(Incoming::Put {
                        key: key.to_owned(),
                        payload: sample.payload().to_bytes().into_owned(),
                    });
                }
            })
            .wait()
            .map_err(io_error("subscribe", key_expr))?;
        self.subscribers.push(subscriber);
        Ok(())
    }

    fn declare_queryable(&mut self, key_expr: &str) -> Result<()> {
        let full = self.full_key(key_expr, true)?;
        let sender = self.sender.clone();
        let prefix = self.prefix.clone();
        let queryable = self
            .session
            .declare_queryable(full)
            .callback(move |query| {
                if let Some(key) = query.key_expr().as_str().strip_prefix(&prefix) {
                    let key = key.to_owned();
                    let _ = sender.send(Incoming::Query { key, query });
                }
            })
            .wait()
            .map_err(io_error("declare_queryable", key_expr))?;
        self.queryables.push(queryable);
        Ok(())
    }

    fn reply(&mut self, id: QueryId, payload: &[u8]) -> Result<()> {
        let Some(query) = self.pending.remove(&id.0) else {
            return Err(TransportError::Io {
                operation: "reply",
                key: format!("query #{} under `{}`", id.0, self.prefix),
                reason: "no such query pending here (unknown or already answered)".to_owned(),
            });
        };
        let key = query.key_expr().clone();
        query
            .reply(key.clone(), payload)
            .wait()
            .map_err(io_error("reply", key.as_str()))
        // Dropping `query` tells the asker that no more replies come.
    }

    fn get(&mut self, key: &str, timeout: Duration) -> Result<Option<Vec<u8>>> {
        let full = self.full_key(key, false)?;
        let deadline = Instant::now() + timeout;
        let replies = self
            .session
            .get(full)
            // Each reply as it comes (the default holds them back until every queryable is done).
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .wait()
            .map_err(io_error("get", key))?;
        loop {
            match replies.recv_deadline(deadline) {
                Ok(Some(reply)) => {
                    if let Ok(sample) = reply.result() {
                        return Ok(Some(sample.payload().to_bytes().into_owned()));
                    }
                    // An error reply: wait for a proper one from another queryable.
                }
                // Deadline passed, or the query finished without a proper reply.
                Ok(None) | Err(_) => return Ok(None),
            }
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Received>> {
        match self.receiver.recv_timeout(timeout) {
            Ok(Incoming::Put { key, payload }) => Ok(Some(Received::Put { key, payload })),
            Ok(Incoming::Query { key, query }) => {
                let id = self.next_query;
                self.next_query += 1;
                self.pending.insert(id, query);
                Ok(Some(Received::Query {
                    key,
                    id: QueryId(id),
                }))
            }
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(TransportError::Closed),
        }
    }
}

impl Drop for ZenohTransport {
    fn drop(&mut self) {
        // Unanswered queries are finished (their askers stop waiting), declarations undone,
        // then the session closed before the sockets are needed again.
        self.pending.clear();
        self.subscribers.clear();
        self.queryables.clear();
        let _ = self.session.close().wait();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// The bound on every wait: generous for a loaded machine, never reached when working.
    const BOUND: Duration = Duration::from_secs(20);

    /// A fresh directory for one test's sockets, removed afterwards.
    struct SocketDir(PathBuf);

    impl SocketDir {
        fn new(test: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("wm-zenoh-{}-{test}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn endpoint(&self) -> String {
            format!("unixsock-stream/{}", self.0.join("peer.sock").display())
        }
    }

    impl Drop for SocketDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// A TCP endpoint on a port free a moment ago (Zenoh listens on port 0, but a peer
    /// could not learn the port without Zenoh's unstable API).
    fn free_tcp_endpoint() -> String {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        format!("tcp/127.0.0.1:{port}")
    }

    fn listening(run_id: &str, endpoint: &str) -> ZenohTransport {
        let mut options = ZenohOptions::new(run_id);
        options.listen = vec![endpoint.to_owned()];
        ZenohTransport::open(&options).unwrap()
    }

    /// Opens a peer of `run_id` connected to `endpoint`. Opening returns once the peer is
    /// connected and has the listener's declarations (Zenoh's start conditions), or after
    /// the delay (Zenoh sometimes misses the start conditions and waits it out, so it is
    /// a few seconds, not the bound): declare on the listener first, then connect.
    fn connected(run_id: &str, endpoint: &str) -> ZenohTransport {
        let mut options = ZenohOptions::new(run_id);
        options.connect = vec![endpoint.to_owned()];
        options.scouting_delay_ms = Some(3000);
        let transport = ZenohTransport::open(&options).unwrap();
        assert_eq!(transport.peer_count(), 1, "not connected to {endpoint}");
        transport
    }

    fn put(key: &str, payload: &[u8]) -> Received {
        Received::Put {
            key: key.to_owned(),
            payload: payload.to_vec(),
        }
    }

    /// Publishes a few keys from `b` and checks that `a` (subscribed to `sample/**`) gets
    /// exactly the matching ones, in order.
    fn samples_flow(mut a: ZenohTransport, mut b: ZenohTransport) {
        b.put("sample/youbot_a", b"1").unwrap();
        b.put("other/youbot_a", b"not for a").unwrap();
        b.put("sample/youbot_a/vicon/7", b"2").unwrap();
        b.put("sample", b"3").unwrap(); // `**` matches zero chunks too
        b.put("sample/end", b"4").unwrap();
        let mut got = Vec::new();
        while got.last() != Some(&put("sample/end", b"4")) {
            got.push(a.recv_timeout(BOUND).unwrap().expect("a sample in time"));
        }
        assert_eq!(
            got,
            [
                put("sample/youbot_a", b"1"),
                put("sample/youbot_a/vicon/7", b"2"),
                put("sample", b"3"),
                put("sample/end", b"4"),
            ]
        );
    }

    #[test]
    fn samples_cross_a_unix_socket_to_matching_subscribers_in_order() {
        let dir = SocketDir::new("unix");
        let mut a = listening("unix", &dir.endpoint());
        a.subscribe("sample/**").unwrap();
        let b = connected("unix", &dir.endpoint());
        samples_flow(a, b);
    }

    #[test]
    fn samples_cross_tcp_on_loopback() {
        let endpoint = free_tcp_endpoint();
        let mut a = listening("tcp", &endpoint);
        a.subscribe("sample/**").unwrap();
        let b = connected("tcp", &endpoint);
        samples_flow(a, b);
    }

    #[test]
    fn a_query_is_answered_by_the_peer_serving_it() {
        let dir = SocketDir::new("query");
        let mut application = listening("query", &dir.endpoint());
        application.declare_queryable("snapshot/*").unwrap();
        let mut system = connected("query", &dir.endpoint());
        std::thread::scope(|scope| {
            let server = scope.spawn(move || {
                let Some(Received::Query { key, id }) = application.recv_timeout(BOUND).unwrap()
                else {
                    panic!("no query came");
                };
                application
                    .reply(id, format!("state of {key}").as_bytes())
                    .unwrap();
                assert!(application.reply(id, b"again").is_err());
                // A second query, left unanswered: dropping it ends the asker's wait.
                let Some(Received::Query { .. }) = application.recv_timeout(BOUND).unwrap() else {
                    panic!("no second query came");
                };
                drop(application);
            });
            let answer = system.get("snapshot/model", BOUND).unwrap();
            assert_eq!(answer.as_deref(), Some(&b"state of snapshot/model"[..]));
            assert_eq!(system.get("snapshot/model", BOUND).unwrap(), None);
            server.join().unwrap();
        });
    }

    #[test]
    fn two_runs_on_one_network_never_cross() {
        let dir = SocketDir::new("runs");
        let mut a = listening("run_one", &dir.endpoint());
        a.subscribe("**").unwrap();
        a.declare_queryable("snapshot").unwrap();
        let mut other_run = connected("run_two", &dir.endpoint());
        let mut same_run = connected("run_one", &dir.endpoint());
        other_run.put("sample/x", b"from run two").unwrap();
        // Nobody serves `snapshot` in run two: no answer (and `a` sees no query).
        assert_eq!(
            other_run
                .get("snapshot", Duration::from_millis(500))
                .unwrap(),
            None
        );
        same_run.put("sample/x", b"from run one").unwrap();
        assert_eq!(
            a.recv_timeout(BOUND).unwrap(),
            Some(put("sample/x", b"from run one"))
        );
        // Anything of run two would have come by now (it was sent first).
        assert_eq!(a.recv_timeout(Duration::from_millis(500)).unwrap(), None);
    }

    #[test]
    fn bad_options_are_refused_with_the_endpoints_named() {
        for (run_id, listen) in [
            ("a/b", "tcp/127.0.0.1:0"),
            ("**", "tcp/127.0.0.1:0"),
            ("ok", "nonsense"),
        ] {
            let mut options = ZenohOptions::new(run_id);
            options.listen = vec![listen.to_owned()];
            match ZenohTransport::open(&options) {
                Err(TransportError::Open { endpoint, .. }) => {
                    assert!(
                        endpoint.contains(run_id) && endpoint.contains(listen),
                        "{endpoint}"
                    );
                }
                other => panic!("{run_id} {listen}: {other:?}"),
            }
        }
        let dir = SocketDir::new("in_use");
        let _first = listening("in_use", &dir.endpoint());
        let mut options = ZenohOptions::new("in_use");
        options.listen = vec![dir.endpoint()];
        assert!(matches!(
            ZenohTransport::open(&options),
            Err(TransportError::Open { .. })
        ));
    }
}
