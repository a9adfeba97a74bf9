//! When sensors measure and how their data reaches receivers: schedules, links, seeded
//! noise, and the outbox of data in flight.

use std::sync::Arc;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::TimingConfig;
use worldmodel::LaserScan;
use worldmodel::Sample;

/// Tolerance when comparing step times to due times, seconds.
const TIME_EPS_SECS: f64 = 1e-9;

/// Measures at a fixed rate: due at the first step at or after each period. Validation keeps
/// the rate at most one reading per physics step; a rate above it (or a first call late by
/// many periods) still costs one call: the periods missed are skipped, never looped over.
#[derive(Clone, Debug)]
pub(crate) struct Schedule {
    period_secs: f64,
    next_due_secs: f64,
}

impl Schedule {
    pub(crate) fn new(rate_hz: f64) -> Self {
        Self {
            period_secs: 1.0 / rate_hz,
            next_due_secs: 0.0,
        }
    }

    /// Whether a measurement is due at `t_secs`; advances to the next period if so.
    pub(crate) fn due(&mut self, t_secs: f64) -> bool {
        if t_secs + TIME_EPS_SECS < self.next_due_secs {
            return false;
        }
        // One period on: the case of every rate at most the step rate.
        self.next_due_secs += self.period_secs;
        if self.next_due_secs <= t_secs + TIME_EPS_SECS {
            // Several periods behind: jump them in one go.
            let behind = ((t_secs + TIME_EPS_SECS - self.next_due_secs) / self.period_secs).floor();
            self.next_due_secs += (behind + 1.0) * self.period_secs;
            if self.next_due_secs <= t_secs + TIME_EPS_SECS || self.next_due_secs.is_nan() {
                // The period vanishes next to the time (or is not a number): due next step.
                self.next_due_secs = t_secs + 2.0 * TIME_EPS_SECS;
            }
        }
        true
    }
}

/// Transport of readings: latency, jitter and dropout windows.
#[derive(Clone, Debug)]
pub(crate) struct Link {
    latency_secs: f64,
    jitter_secs: f64,
    dropouts: Vec<[f64; 2]>,
}

impl Link {
    pub(crate) fn new(t: &TimingConfig) -> Self {
        Self {
            latency_secs: t.latency_secs,
            jitter_secs: t.jitter_secs,
            dropouts: t.dropouts.clone(),
        }
    }

    /// Whether a reading measured at `t_secs` is lost.
    pub(crate) fn lost(&self, t_secs: f64) -> bool {
        self.dropouts
            .iter()
            .any(|[a, b]| t_secs >= *a && t_secs <= *b)
    }

    /// Transport delay of one reading, seconds.
    pub(crate) fn delay_secs(&self, rng: &mut StdRng) -> f64 {
        if self.jitter_secs > 0.0 {
            self.latency_secs + self.jitter_secs * rng.random::<f64>()
        } else {
            self.latency_secs
        }
    }
}

/// A sensor's own random generator, seeded from the world seed and the sensor id (so adding
/// a sensor does not change the noise of the others).
pub(crate) fn sensor_rng(seed: u64, sensor_id: &str) -> StdRng {
    // FNV-1a: stable across runs and platforms, unlike the std hasher.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in sensor_id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    StdRng::seed_from_u64(seed ^ h)
}

/// A zero-mean Gaussian draw with standard deviation `std_dev`.
pub(crate) fn gaussian(rng: &mut StdRng, std_dev: f64) -> f64 {
    if std_dev > 0.0 {
        let z: f64 = rng.sample(StandardNormal);
        z * std_dev
    } else {
        0.0
    }
}

/// Data in flight.
#[derive(Clone, Debug)]
pub(crate) enum Payload {
    Sample(Sample),
    Scan(LaserScan),
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    arrive_secs: f64,
    seq: u64,
    /// Index into [`Outbox::slots`] (the heap moves only this small key around).
    slot: usize,
}

// Min-heap order: earliest arrival first, then send order.
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other
            .arrive_secs
            .total_cmp(&self.arrive_secs)
            .then(other.seq.cmp(&self.seq))
    }
}

impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}

impl Eq for Pending {}

/// Everything sent and not yet arrived. The payloads wait in reused slots and the receivers
/// are interned, so sending allocates nothing once the slots have grown to the data in flight.
#[derive(Clone, Debug, Default)]
pub(crate) struct Outbox {
    pending: std::collections::BinaryHeap<Pending>,
    /// Payloads in flight with their receiver (index into `receivers`); `None` = free.
    slots: Vec<Option<(usize, Payload)>>,
    free: Vec<usize>,
    receivers: Vec<Arc<str>>,
    next_seq: u64,
}

impl Outbox {
    pub(crate) fn send(&mut self, arrive_secs: f64, receiver: &str, payload: Payload) {
        let r = match self.receivers.iter().position(|name| &**name == receiver) {
            Some(r) => r,
            None => {
                self.receivers.push(receiver.into());
                self.receivers.len() - 1
            }
        };
        let slot = match self.free.pop() {
            Some(slot) => {
                if let Some(s) = self.slots.get_mut(slot) {
                    *s = Some((r, payload));
                }
                slot
            }
            None => {
                self.slots.push(Some((r, payload)));
                self.slots.len() - 1
            }
        };
        self.pending.push(Pending {
            arrive_secs,
            seq: self.next_seq,
            slot,
        });
        self.next_seq += 1;
    }

    /// Removes and hands to `deliver` what has arrived by `t_secs`, by arrival time then
    /// send order.
    pub(crate) fn arrived(&mut self, t_secs: f64, mut deliver: impl FnMut(&Arc<str>, Payload)) {
        while self
            .pending
            .peek()
            .is_some_and(|p| p.arrive_secs <= t_secs + TIME_EPS_SECS)
        {
            let Some(p) = self.pending.pop() else {
                break;
            };
            if let Some((r, payload)) = self.slots.get_mut(p.slot).and_then(Option::take) {
                self.free.push(p.slot);
                if let Some(receiver) = self.receivers.get(r) {
                    deliver(receiver, payload);
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    #[test]
    fn schedule_fires_once_per_period_on_a_coarser_step() {
        // 100 Hz on a 120 Hz step: 100 readings in [0, 1) s (due at 0, 0.01, ..., 0.99).
        let mut s = Schedule::new(100.0);
        let fired = (1..120).filter(|k| s.due(f64::from(*k) / 120.0)).count();
        assert_eq!(fired, 100);
    }

    #[test]
    fn a_rate_above_the_step_rate_fires_once_a_step_and_returns() {
        // 1 MHz on a 100 Hz step (refused by validation, yet no hang): due at every step,
        // and the next due time lies within one period after it.
        let mut s = Schedule::new(1e6);
        assert!((1..=100).all(|k| s.due(f64::from(k) / 100.0)));
        assert!(s.next_due_secs > 1.0 && s.next_due_secs <= 1.0 + 1e-6 + 1e-9);
        // A period that vanishes next to the time: still one call.
        let mut s = Schedule::new(1e300);
        assert!(s.due(1e6));
        assert!(s.next_due_secs > 1e6);
    }

    #[test]
    fn outbox_delivers_in_arrival_order_and_only_when_due() {
        let mut o = Outbox::default();
        let s = |t| Payload::Sample(Sample::new(t, "x", worldmodel::Measurement::Distance(1.0)));
        o.send(0.3, "a", s(0.0));
        o.send(0.1, "a", s(0.05));
        let stamps_until = |o: &mut Outbox, t: f64| {
            let mut stamps = Vec::new();
            o.arrived(t, |_, p| {
                if let Payload::Sample(s) = p {
                    stamps.push(s.stamp_secs);
                }
            });
            stamps
        };
        assert!(stamps_until(&mut o, 0.05).is_empty());
        let stamps = stamps_until(&mut o, 0.35);
        assert_eq!(stamps, vec![0.05, 0.0]);
    }
}
