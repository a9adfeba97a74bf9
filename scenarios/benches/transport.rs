//! Criterion bench of one sensor sample through each transport (issue 18): encode, publish,
//! receive on the subscriber's side, decode; one message in flight at a time, so the time per
//! iteration is the whole one-way trip. Zenoh: two peer sessions in this process over a
//! unix socket (the `zenoh` feature); memory: two endpoints of one hub.
//!
//! `cargo bench -p scenarios --no-default-features --features zenoh --bench transport`

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    missing_docs,
    reason = "bench"
)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use scenarios::transport::{MemoryHub, Received, Transport, decode, encode};
use serde::{Deserialize, Serialize};

/// A sample's size on the wire: a sensor id, a stamp, seven values (a pose and then some).
#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct Sample {
    sensor: String,
    stamp_secs: f64,
    values: [f64; 7],
}

const KEY: &str = "sample/youbot_a/vicon";
const BOUND: Duration = Duration::from_secs(10);

fn sample(i: u64) -> Sample {
    let t = i as f64 * 0.01;
    Sample {
        sensor: "youbot_a/vicon".to_owned(),
        stamp_secs: t,
        values: [t, 1.0 + t, 0.1, 0.0, 0.0, 0.3826834, 0.9238795],
    }
}

/// One trip: encode and publish from `from`, receive and decode at `to`.
fn trip(from: &mut impl Transport, to: &mut impl Transport, i: u64) -> Sample {
    from.put(KEY, &encode(&sample(i)).unwrap()).unwrap();
    match to.recv_timeout(BOUND).unwrap() {
        Some(Received::Put { payload, .. }) => decode(&payload).unwrap(),
        other => panic!("expected a sample, got {other:?}"),
    }
}

fn one_sample(c: &mut Criterion) {
    let mut group = c.benchmark_group("one sample: encode + publish + receive + decode");
    let hub = MemoryHub::new();
    let (mut sim, mut system) = (hub.endpoint("sim"), hub.endpoint("system"));
    system.subscribe("sample/**").unwrap();
    let mut i = 0;
    group.bench_function("memory", |b| {
        b.iter(|| {
            i += 1;
            black_box(trip(&mut sim, &mut system, i))
        });
    });
    #[cfg(feature = "zenoh")]
    {
        use scenarios::transport::{ZenohOptions, ZenohTransport};
        let dir = std::env::temp_dir().join(format!("wm-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let endpoint = format!("unixsock-stream/{}", dir.join("bench.sock").display());
        let mut listen = ZenohOptions::new("bench");
        listen.listen = vec![endpoint.clone()];
        let mut system = ZenohTransport::open(&listen).unwrap();
        system.subscribe("sample/**").unwrap();
        let mut connect = ZenohOptions::new("bench");
        connect.connect = vec![endpoint];
        connect.scouting_delay_ms = Some(10_000);
        let mut sim = ZenohTransport::open(&connect).unwrap();
        assert_eq!(sim.peer_count(), 1);
        group.bench_function("zenoh unix socket", |b| {
            b.iter(|| {
                i += 1;
                black_box(trip(&mut sim, &mut system, i))
            });
        });
        drop((sim, system));
        let _ = std::fs::remove_dir_all(&dir);
    }
    group.finish();
}

criterion_group!(benches, one_sample);
criterion_main!(benches);
