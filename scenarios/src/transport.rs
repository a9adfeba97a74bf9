//! How the roles of a distributed run talk: a byte-level publish/subscribe transport behind
//! one trait (paper §3 Fig. 2: two youBot systems, an application, Vicon over WiFi).
//!
//! Keys are relative to the run's namespace (`wm/<run id>/`), which each transport prefixes,
//! so parallel runs never cross. Payloads are the versioned envelopes of [`codec`]. Two
//! implementations: [`MemoryHub`] (in-process, lock-step: what the single-process run and the
//! bit-identity tests go through) and, behind the `zenoh` feature, `ZenohTransport`.
//!
//! The trait is synchronous: a role's loop publishes what it decided and then waits (bounded)
//! for what it needs next.

use std::time::Duration;

mod codec;
mod key;
mod memory;
#[cfg(feature = "zenoh")]
mod zenoh;

pub use codec::{CodecError, MAGIC, WIRE_VERSION, decode, encode};
pub use memory::{MemoryHub, MemoryTransport};
#[cfg(feature = "zenoh")]
pub use zenoh::{ZenohOptions, ZenohTransport};

/// What went wrong in a transport.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The transport could not be opened (bad endpoint, socket in use, ...).
    #[error("transport: cannot open `{endpoint}`: {reason}")]
    Open {
        /// The endpoint (or configuration) that failed.
        endpoint: String,
        /// Why.
        reason: String,
    },
    /// A key or key expression was refused.
    #[error("transport: bad key expression `{key}`: {reason}")]
    Key {
        /// The key as given (relative to the namespace).
        key: String,
        /// Why.
        reason: String,
    },
    /// Publishing, subscribing or receiving failed.
    #[error("transport: {operation} on `{key}` failed: {reason}")]
    Io {
        /// What was being done (`put`, `subscribe`, `get`, `reply`, `recv`).
        operation: &'static str,
        /// The key involved.
        key: String,
        /// Why.
        reason: String,
    },
    /// Every peer is gone: nothing can arrive any more.
    #[error("transport: closed")]
    Closed,
}

/// A `Result` with a [`TransportError`].
pub type Result<T> = std::result::Result<T, TransportError>;

/// Identifies a query a queryable received, to [`Transport::reply`] to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct QueryId(pub u64);

/// One message as it arrived.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Received {
    /// A sample published on `key` (relative to the namespace).
    Put {
        /// The key it was published on.
        key: String,
        /// Its payload.
        payload: Vec<u8>,
    },
    /// A query on a key this transport serves ([`Transport::declare_queryable`]).
    Query {
        /// The key asked for.
        key: String,
        /// Answer with [`Transport::reply`].
        id: QueryId,
    },
}

/// A publish/subscribe transport with queries, scoped to one run's namespace.
pub trait Transport {
    /// Publishes `payload` on `key` (no wildcards).
    ///
    /// # Errors
    /// A bad key, or the transport failed.
    fn put(&mut self, key: &str, payload: &[u8]) -> Result<()>;

    /// Receives from now on every message published on keys matching `key_expr` (`*` one
    /// chunk, `**` any number, as in Zenoh key expressions).
    ///
    /// # Errors
    /// A bad key expression, or the transport failed.
    fn subscribe(&mut self, key_expr: &str) -> Result<()>;

    /// Serves queries on keys matching `key_expr`: they arrive through [`Transport::recv_timeout`]
    /// as [`Received::Query`].
    ///
    /// # Errors
    /// A bad key expression, or the transport failed.
    fn declare_queryable(&mut self, key_expr: &str) -> Result<()>;

    /// Answers the query `id` with `payload`.
    ///
    /// # Errors
    /// An unknown or already answered query, or the transport failed.
    fn reply(&mut self, id: QueryId, payload: &[u8]) -> Result<()>;

    /// Asks the queryable serving `key` and waits at most `timeout` for its answer; `None`
    /// when none came in time.
    ///
    /// # Errors
    /// A bad key, or the transport failed.
    fn get(&mut self, key: &str, timeout: Duration) -> Result<Option<Vec<u8>>>;

    /// The next message, waiting at most `timeout`; `None` when none came in time.
    ///
    /// # Errors
    /// The transport failed or closed.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Received>>;
}
