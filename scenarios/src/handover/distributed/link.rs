//! A system's sample topic with the faults of a run: seeded loss, extra delay with jitter.

use super::*;

/// A system's sample topic as the fault injection makes it: seeded loss, and extra delay
/// with jitter that keeps the order (in simulated time, so a lock-step run stays
/// deterministic).
pub(super) struct Link {
    loss: f64,
    delay_secs: f64,
    jitter_secs: f64,
    rng: rand::rngs::StdRng,
    queue: VecDeque<(f64, Sample)>,
}

impl Link {
    /// The link to `system` in a run of `seed`: its own generator (the seed and the name).
    pub(super) fn new(settings: &NodeSettings, seed: u64, system: &str) -> Self {
        use rand::SeedableRng as _;
        let salt = system
            .bytes()
            .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(u64::from(b)));
        Self {
            loss: settings.loss,
            delay_secs: settings.delay_secs,
            jitter_secs: settings.jitter_secs,
            rng: rand::rngs::StdRng::seed_from_u64(seed ^ salt),
            queue: VecDeque::new(),
        }
    }

    /// Whether the next sample gets through.
    pub(super) fn pass(&mut self) -> bool {
        self.loss <= 0.0 || rand::Rng::random::<f64>(&mut self.rng) >= self.loss
    }

    /// A sample that reached the system at `t`: it is due after the extra delay, and never
    /// before the one sent before it.
    pub(super) fn send(&mut self, t: f64, sample: Sample) {
        let mut due = t + self.delay_secs;
        if self.jitter_secs > 0.0 {
            due += self.jitter_secs * rand::Rng::random::<f64>(&mut self.rng);
        }
        if let Some((last, _)) = self.queue.back() {
            due = due.max(*last);
        }
        self.queue.push_back((due, sample));
    }

    /// The next sample due at `t`.
    pub(super) fn due(&mut self, t: f64) -> Option<Sample> {
        if self.queue.front().is_some_and(|(due, _)| *due <= t) {
            self.queue.pop_front().map(|(_, s)| s)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use worldmodel::Measurement;

    fn sample(stamp: f64) -> Sample {
        Sample::new(stamp, "odometry", Measurement::Distance(stamp))
    }

    fn link(loss: f64, delay: f64, jitter: f64) -> Link {
        let settings = NodeSettings {
            loss,
            delay_secs: delay,
            jitter_secs: jitter,
            ..NodeSettings::default()
        };
        Link::new(&settings, 7, "youbot_b")
    }

    #[test]
    fn a_delayed_link_keeps_the_order_and_the_delay() {
        let mut link = link(0.0, 0.1, 0.05);
        // Sent at 0.00, 0.01, ..., 0.09: each due between t + 0.1 and t + 0.15, in order.
        for k in 0..10 {
            let t = f64::from(k) * 0.01;
            assert!(link.pass());
            link.send(t, sample(t));
        }
        // The jitter would put some due before the one sent before it: the link holds it.
        let dues: Vec<f64> = link.queue.iter().map(|(due, _)| *due).collect();
        assert!(
            dues.windows(2).all(|w| w[0] <= w[1]),
            "a link does not reorder: {dues:?}"
        );
        assert!(link.due(0.099).is_none(), "nothing before the delay");
        let mut got = Vec::new();
        let mut t = 0.0;
        while got.len() < 10 {
            t += 0.001;
            assert!(t < 0.25, "every sample due by 0.09 + 0.15");
            while let Some(s) = link.due(t) {
                assert!(t >= s.stamp_secs + 0.1 - 1e-12, "{t} for {}", s.stamp_secs);
                got.push(s.stamp_secs);
            }
        }
        assert_eq!(got.len(), 10);
    }

    #[test]
    fn a_lossy_link_loses_about_its_share() {
        let mut link = link(0.05, 0.0, 0.0);
        let lost = (0..20_000).filter(|_| !link.pass()).count();
        // Binomial(20000, 0.05): mean 1000, standard deviation 30.8; 4 sigma either side.
        assert!((877..=1123).contains(&lost), "{lost}");
        let mut none = self::link(0.0, 0.0, 0.0);
        assert!((0..1000).all(|_| none.pass()));
    }
}
