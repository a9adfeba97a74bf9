//! Monte Carlo runs: the same experiment over many seeds, in parallel on all cores.

use rayon::prelude::*;

/// Runs `f` once per seed on rayon's thread pool (all cores, or `RAYON_NUM_THREADS`) and
/// returns the results in the order of `seeds` — the same as running them one after the
/// other, since each run depends on its seed only.
///
/// A progress bar labelled `label` is drawn on stderr when stderr is a terminal, there is
/// more than one seed and the runs take longer than about a second (`progress::Progress`).
///
/// ```
/// let squares = scenarios::run_seeds(&[3, 1, 2], "squares", |seed| seed * seed);
/// assert_eq!(squares, [9, 1, 4]);
/// ```
pub fn run_seeds<R: Send>(seeds: &[u64], label: &str, f: impl Fn(u64) -> R + Sync) -> Vec<R> {
    let bar = (seeds.len() > 1)
        .then(|| crate::progress::Progress::new(label, seeds.len() as u64, "runs"));
    seeds
        .par_iter()
        .map(|&seed| {
            let result = f(seed);
            if let Some(bar) = &bar {
                bar.inc(1);
            }
            result
        })
        .collect()
}

/// A world model of `model`, every view on `estimator` when given (`--estimator`), else
/// on the model file's choice.
///
/// # Errors
/// The model refuses the estimator for a system.
pub(crate) fn world_with(
    model: &worldmodel::Model,
    estimator: Option<worldmodel::EstimatorKind>,
) -> anyhow::Result<worldmodel::World> {
    let mut world = worldmodel::World::from_model(model.clone());
    if let Some(kind) = estimator {
        for system in world.model().systems().to_vec() {
            world.set_estimator(&system, kind)?;
        }
    }
    Ok(world)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_in_seed_order_whatever_the_run_times() {
        // Later seeds finish first: the order must still be the seeds'.
        let seeds: Vec<u64> = (0..16).collect();
        let results = run_seeds(&seeds, "test", |seed| {
            std::thread::sleep(std::time::Duration::from_millis(16 - seed));
            seed * 10
        });
        let expected: Vec<u64> = (0..16).map(|s| s * 10).collect();
        assert_eq!(results, expected);
    }

    #[test]
    fn no_seeds_no_results() {
        assert!(run_seeds(&[], "none", |seed| seed).is_empty());
    }
}

/// Checks that the simulation of a scenario file delivers every sensor of its `[model]` to
/// every system the model lists for it (a system the model names but `[sim]` never sends to
/// would just have no data, silently), and that every sensor `[sim]` delivers has an
/// observation in `[model]` for that system (its samples would be refused mid-run).
///
/// # Errors
/// The first observation whose sensor does not reach a system it names, with the file.
pub(crate) fn check_deliveries(
    model: &worldmodel::Model,
    sim: &sim::SimConfig,
    text: &str,
    file: &str,
) -> anyhow::Result<()> {
    // A sample the model has no observation for would be refused mid-run.
    for (sensor, system) in &sim.deliveries() {
        let observed = model
            .observation_of(sensor)
            .ok()
            .and_then(|id| model.observation(id))
            .is_some_and(|o| o.systems.iter().any(|s| s == system));
        if !observed {
            // Where the file first names the sensor (its [sim] entry, which comes first).
            let at = text
                .find(&format!("\"{sensor}\""))
                .map(|offset| worldmodel::line_column(text, offset))
                .map_or_else(|| file.to_string(), |(l, c)| format!("{file}:{l}:{c}"));
            anyhow::bail!(
                "{at}: [sim] delivers sensor `{sensor}` to system `{system}`, but no [model] observation of it goes to that system"
            );
        }
    }
    if let Some(u) = undelivered(model, sim).first() {
        // The observation's `sensor = "..."` line in [model].
        let at = text
            .find(&format!("sensor = \"{}\"", u.sensor))
            .map(|offset| worldmodel::line_column(text, offset))
            .map_or_else(|| file.to_string(), |(l, c)| format!("{file}:{l}:{c}"));
        anyhow::bail!(
            "{at}: [model] sensor `{}` goes to system `{}`, but [sim] delivers it to {}",
            u.sensor,
            u.system,
            if u.delivered_to.is_empty() {
                "no system".to_string()
            } else {
                format!("{:?} only", u.delivered_to)
            }
        );
    }
    Ok(())
}

/// Every `(sensor, system)` of the `[model]` observations that `[sim]` does not deliver, in
/// the model's order (what `scenarios lint` reports and a run refuses).
pub(crate) fn undelivered(
    model: &worldmodel::Model,
    sim: &sim::SimConfig,
) -> Vec<crate::lint::Undelivered> {
    let deliveries = sim.deliveries();
    let mut out = Vec::new();
    for (_, o) in model.observations() {
        for system in &o.systems {
            if !deliveries
                .iter()
                .any(|(sensor, to)| sensor == &o.sensor && to == system)
            {
                out.push(crate::lint::Undelivered {
                    sensor: o.sensor.clone(),
                    system: system.clone(),
                    delivered_to: deliveries
                        .iter()
                        .filter(|(sensor, _)| sensor == &o.sensor)
                        .map(|(_, to)| to.clone())
                        .collect(),
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod delivery_tests {
    /// The shipped handover shares each arm's joint states; without `shared_with` the other
    /// view would name sensors that never reach it, and that is refused, naming the sensor.
    #[test]
    #[allow(clippy::unwrap_used)] // test
    fn a_model_sensor_the_simulation_does_not_deliver_is_refused() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let model = worldmodel::parse_model(&text, "handover.toml").unwrap();
        let sim = sim::SimConfig::from_toml_str(&text, "handover.toml").unwrap();
        assert!(super::check_deliveries(&model, &sim, &text, "handover.toml").is_ok());
        let unshared = text.replace("shared_with = [\"youbot_b\"]", "");
        assert_ne!(unshared, text);
        let sim = sim::SimConfig::from_toml_str(&unshared, "handover.toml").unwrap();
        let err = super::check_deliveries(&model, &sim, &unshared, "handover.toml").unwrap_err();
        assert_eq!(
            err.to_string(),
            "handover.toml:329:1: [model] sensor `arm_a_j1` goes to system `youbot_b`, but [sim] delivers it to [\"youbot_a\"] only"
        );
    }

    /// The other way (found by the scenario fuzzer): `[sim]` delivers a sensor that the
    /// `[model]` has no observation of; refused at load, at the sensor's `[sim]` entry.
    #[test]
    #[allow(clippy::unwrap_used)] // test
    fn a_simulated_sensor_the_model_does_not_observe_is_refused_at_its_entry() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let from = "sensor = \"gripper_b_f2\"\nkind = \"state\"";
        assert_eq!(text.matches(from).count(), 1);
        let unobserved = text.replacen(from, "sensor = \"gripper_b_f3\"\nkind = \"state\"", 1);
        let model = worldmodel::parse_model(&unobserved, "handover.toml").unwrap();
        let sim = sim::SimConfig::from_toml_str(&unobserved, "handover.toml").unwrap();
        let err = super::check_deliveries(&model, &sim, &unobserved, "handover.toml").unwrap_err();
        // `"gripper_b_f2"` first appears in [sim.robots.gripper_encoder] of youBot B, line
        // 194, column 30 (`sensors = ["gripper_b_f1", "gripper_b_f2"]`).
        assert!(
            err.to_string().starts_with(
                "handover.toml:188:28: [sim] delivers sensor `gripper_b_f2` to system `youbot_b`"
            ),
            "{err}"
        );
    }
}
