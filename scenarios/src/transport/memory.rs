//! The in-process transport: endpoints of one [`MemoryHub`] deliver to each other through
//! shared queues, in publication order, with no thread and no clock of their own. What the
//! single-process run and the bit-identity tests go through.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use super::key::{check_key, key_expr_matches};
use super::{QueryId, Received, Result, Transport, TransportError};

/// An in-process bus: every [`MemoryTransport`] made by [`MemoryHub::endpoint`] hears what the
/// others (and itself) publish on keys it subscribed to, as Zenoh peers of one run do.
///
/// Delivery is deterministic: each endpoint's queue holds the messages in the order they were
/// published, one copy per matching subscription (as one Zenoh session with two matching
/// subscribers receives a sample twice). The hub is `Send + Sync` and cheap to clone, so the
/// endpoints may also live in threads of their own; [`Transport::get`] needs that (or its
/// timeout) when a query is served: the serving endpoint answers from its own loop.
///
/// # Example
/// ```
/// use std::time::Duration;
/// use scenarios::transport::{MemoryHub, Received, Transport};
///
/// let hub = MemoryHub::new();
/// let mut sim = hub.endpoint("sim");
/// let mut system = hub.endpoint("system:youbot_a");
/// system.subscribe("sample/youbot_a/**").unwrap();
/// sim.put("sample/youbot_a/odometry", b"x").unwrap();
/// sim.put("sample/youbot_b/odometry", b"y").unwrap();
/// let first = system.recv_timeout(Duration::ZERO).unwrap();
/// assert_eq!(
///     first,
///     Some(Received::Put { key: "sample/youbot_a/odometry".into(), payload: b"x".to_vec() })
/// );
/// assert_eq!(system.recv_timeout(Duration::ZERO).unwrap(), None);
/// ```
#[derive(Clone, Debug, Default)]
pub struct MemoryHub {
    shared: Arc<Shared>,
}

#[derive(Debug, Default)]
struct Shared {
    state: Mutex<HubState>,
    /// Signalled on every delivery and every reply.
    changed: Condvar,
}

#[derive(Debug, Default)]
struct HubState {
    endpoints: Vec<Endpoint>,
    next_query: u64,
    /// The queries whose asker still waits, and the answer once one came.
    answers: HashMap<u64, Option<Vec<u8>>>,
}

#[derive(Debug, Default)]
struct Endpoint {
    open: bool,
    subscriptions: Vec<String>,
    queryables: Vec<String>,
    queue: VecDeque<Received>,
    /// Queries delivered to this endpoint and not answered yet, with their key.
    pending: HashMap<u64, String>,
}

impl MemoryHub {
    /// A hub with no endpoint yet.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A new endpoint on this hub; `name` only shows in `Debug` output and errors.
    #[must_use]
    pub fn endpoint(&self, name: &str) -> MemoryTransport {
        let mut state = self.shared.lock();
        state.endpoints.push(Endpoint {
            open: true,
            ..Endpoint::default()
        });
        MemoryTransport {
            shared: Arc::clone(&self.shared),
            index: state.endpoints.len() - 1,
            name: name.to_owned(),
        }
    }
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, HubState> {
        // A panic while the lock was held left no half-made change behind (every change
        // below is one push or one insert), so the state is usable.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Waits until `done` gives a value or `deadline` passes.
    fn wait_until<T>(
        &self,
        deadline: Instant,
        mut done: impl FnMut(&mut HubState) -> Option<T>,
    ) -> Option<T> {
        let mut state = self.lock();
        loop {
            if let Some(value) = done(&mut state) {
                return Some(value);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            state = self
                .changed
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }
}

/// One endpoint of a [`MemoryHub`]: a role's view of the in-process bus.
#[derive(Debug)]
pub struct MemoryTransport {
    shared: Arc<Shared>,
    index: usize,
    name: String,
}

impl MemoryTransport {
    /// The name given to [`MemoryHub::endpoint`].
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Transport for MemoryTransport {
    fn put(&mut self, key: &str, payload: &[u8]) -> Result<()> {
        check_key(key, false)?;
        let mut state = self.shared.lock();
        for endpoint in state.endpoints.iter_mut().filter(|e| e.open) {
            let copies = endpoint
                .subscriptions
                .iter()
                .filter(|expr| key_expr_matches(expr, key))
                .count();
            for _ in 0..copies {
                endpoint.queue.push_back(Received::Put {
                    key: key.to_owned(),
                    payload: payload.to_vec(),
                });
            }
        }
        drop(state);
        self.shared.changed.notify_all();
        Ok(())
    }

    fn subscribe(&mut self, key_expr: &str) -> Result<()> {
        check_key(key_expr, true)?;
        self.shared.lock().endpoints[self.index]
            .subscriptions
            .push(key_expr.to_owned());
        Ok(())
    }

    fn declare_queryable(&mut self, key_expr: &str) -> Result<()> {
        check_key(key_expr, true)?;
        self.shared.lock().endpoints[self.index]
            .queryables
            .push(key_expr.to_owned());
        Ok(())
    }

    fn reply(&mut self, id: QueryId, payload: &[u8]) -> Result<()> {
        let mut state = self.shared.lock();
        if state.endpoints[self.index].pending.remove(&id.0).is_none() {
            return Err(TransportError::Io {
                operation: "reply",
                key: format!("query #{} at `{}`", id.0, self.name),
                reason: "no such query pending here (unknown or already answered)".to_owned(),
            });
        }
        // Only the first answer counts; one after the asker gave up goes nowhere.
        if let Some(answer @ None) = state.answers.get_mut(&id.0) {
            *answer = Some(payload.to_vec());
        }
        drop(state);
        self.shared.changed.notify_all();
        Ok(())
    }

    fn get(&mut self, key: &str, timeout: Duration) -> Result<Option<Vec<u8>>> {
        check_key(key, false)?;
        let deadline = Instant::now() + timeout;
        let id = {
            let mut state = self.shared.lock();
            let id = state.next_query;
            let mut asked = false;
            for endpoint in state.endpoints.iter_mut().filter(|e| e.open) {
                if endpoint
                    .queryables
                    .iter()
                    .any(|expr| key_expr_matches(expr, key))
                {
                    endpoint.queue.push_back(Received::Query {
                        key: key.to_owned(),
                        id: QueryId(id),
                    });
                    endpoint.pending.insert(id, key.to_owned());
                    asked = true;
                }
            }
            if !asked {
                return Ok(None);
            }
            state.next_query += 1;
            state.answers.insert(id, None);
            id
        };
        self.shared.changed.notify_all();
        let answer = self.shared.wait_until(deadline, |state| {
            state.answers.get_mut(&id).and_then(Option::take)
        });
        self.shared.lock().answers.remove(&id);
        Ok(answer)
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Received>> {
        let deadline = Instant::now() + timeout;
        let index = self.index;
        Ok(self
            .shared
            .wait_until(deadline, |state| state.endpoints[index].queue.pop_front()))
    }
}

impl Drop for MemoryTransport {
    fn drop(&mut self) {
        let mut state = self.shared.lock();
        // The slot stays (indices of the other endpoints do not move) but hears nothing more.
        state.endpoints[self.index] = Endpoint::default();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;

    fn put(key: &str, payload: &[u8]) -> Received {
        Received::Put {
            key: key.to_owned(),
            payload: payload.to_vec(),
        }
    }

    fn drain(transport: &mut MemoryTransport) -> Vec<Received> {
        std::iter::from_fn(|| transport.recv_timeout(Duration::ZERO).unwrap()).collect()
    }

    #[test]
    fn every_matching_subscriber_gets_the_samples_in_publication_order() {
        let hub = MemoryHub::new();
        let mut sim = hub.endpoint("sim");
        let mut a = hub.endpoint("a");
        let mut b = hub.endpoint("b");
        let mut recorder = hub.endpoint("recorder");
        a.subscribe("sample/youbot_a/*").unwrap();
        b.subscribe("sample/youbot_b/*").unwrap();
        recorder.subscribe("**").unwrap();
        sim.put("sample/youbot_a/odometry", b"1").unwrap();
        sim.put("sample/youbot_b/odometry", b"2").unwrap();
        a.put("sample/youbot_a/vicon", b"3").unwrap(); // a hears itself, as in Zenoh
        sim.put("sample/youbot_a/vicon/extra", b"4").unwrap(); // `*` is one chunk
        assert_eq!(
            drain(&mut a),
            [
                put("sample/youbot_a/odometry", b"1"),
                put("sample/youbot_a/vicon", b"3")
            ]
        );
        assert_eq!(drain(&mut b), [put("sample/youbot_b/odometry", b"2")]);
        assert_eq!(
            drain(&mut recorder),
            [
                put("sample/youbot_a/odometry", b"1"),
                put("sample/youbot_b/odometry", b"2"),
                put("sample/youbot_a/vicon", b"3"),
                put("sample/youbot_a/vicon/extra", b"4"),
            ]
        );
        assert!(drain(&mut sim).is_empty());
    }

    #[test]
    fn a_sample_comes_once_per_matching_subscription_and_only_after_subscribing() {
        let hub = MemoryHub::new();
        let mut sim = hub.endpoint("sim");
        let mut a = hub.endpoint("a");
        sim.put("model/change", b"early").unwrap();
        a.subscribe("model/**").unwrap();
        a.subscribe("model/*").unwrap();
        sim.put("model/change", b"late").unwrap();
        assert_eq!(
            drain(&mut a),
            [put("model/change", b"late"), put("model/change", b"late")]
        );
    }

    #[test]
    fn a_dropped_endpoint_hears_nothing_and_the_others_go_on() {
        let hub = MemoryHub::new();
        let mut sim = hub.endpoint("sim");
        let mut a = hub.endpoint("a");
        let mut b = hub.endpoint("b");
        a.subscribe("x").unwrap();
        b.subscribe("x").unwrap();
        drop(a);
        sim.put("x", b"1").unwrap();
        assert_eq!(drain(&mut b), [put("x", b"1")]);
        let mut c = hub.endpoint("c");
        c.subscribe("x").unwrap();
        sim.put("x", b"2").unwrap();
        assert_eq!(drain(&mut b), [put("x", b"2")]);
        assert_eq!(drain(&mut c), [put("x", b"2")]);
    }

    #[test]
    fn a_query_is_answered_by_the_serving_endpoint_through_the_hub() {
        let hub = MemoryHub::new();
        let mut application = hub.endpoint("application");
        let mut system = hub.endpoint("system");
        application.declare_queryable("snapshot/*").unwrap();
        let bound = Duration::from_secs(20);
        std::thread::scope(|scope| {
            let server = scope.spawn(move || {
                let Some(Received::Query { key, id }) = application.recv_timeout(bound).unwrap()
                else {
                    panic!("no query came");
                };
                application
                    .reply(id, format!("state of {key}").as_bytes())
                    .unwrap();
                // Answered: a second reply to the same query is refused.
                assert!(matches!(
                    application.reply(id, b"again"),
                    Err(TransportError::Io {
                        operation: "reply",
                        ..
                    })
                ));
            });
            let answer = system.get("snapshot/model", bound).unwrap();
            assert_eq!(answer.as_deref(), Some(&b"state of snapshot/model"[..]));
            server.join().unwrap();
        });
    }

    #[test]
    fn a_query_nobody_serves_gets_no_answer_and_unknown_replies_are_refused() {
        let hub = MemoryHub::new();
        let mut a = hub.endpoint("a");
        let mut b = hub.endpoint("b");
        b.declare_queryable("snapshot/model").unwrap();
        assert_eq!(a.get("snapshot/other", Duration::ZERO).unwrap(), None);
        // Served, but the server does not answer in time: nothing, and the late answer is
        // dropped without disturbing the next query.
        assert_eq!(
            a.get("snapshot/model", Duration::from_millis(1)).unwrap(),
            None
        );
        let Some(Received::Query { id, .. }) = b.recv_timeout(Duration::ZERO).unwrap() else {
            panic!("the query was not delivered");
        };
        b.reply(id, b"late").unwrap();
        assert!(b.reply(QueryId(id.0 + 100), b"x").is_err());
        assert!(a.reply(id, b"not mine").is_err());
    }

    #[test]
    fn keys_with_wildcards_cannot_be_published_or_asked() {
        let hub = MemoryHub::new();
        let mut a = hub.endpoint("a");
        assert!(matches!(
            a.put("sample/*", b""),
            Err(TransportError::Key { .. })
        ));
        assert!(matches!(
            a.get("snapshot/**", Duration::ZERO),
            Err(TransportError::Key { .. })
        ));
        assert!(matches!(
            a.subscribe("a//b"),
            Err(TransportError::Key { .. })
        ));
    }
}
