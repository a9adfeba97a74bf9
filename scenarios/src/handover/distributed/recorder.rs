//! The `recorder` role: a Rerun recording of what it hears.

use super::*;

/// Runs the `recorder` role: a Rerun recording, written to `save`, of what it hears — the
/// sim's ground truth of the tracked frames (`world/truth/<frame>`), each view's estimates
/// of them (`world/<system>/<frame>`) and their errors (`errors/<system>/<frame>`, m), and
/// the application's topology changes (`log/topology`). It reads nothing but messages.
///
/// # Errors
/// A malformed scenario, the recording cannot be written, a transport failure, a silent run.
pub fn run_recorder(
    options: &HandoverOptions,
    settings: &NodeSettings,
    transport: &mut dyn Transport,
    save: &std::path::Path,
) -> anyhow::Result<TransportFigures> {
    use crate::entity_path;
    let (scenario, _) = load(options)?;
    let frames = crate::handover::tracked_frames(&scenario.app);
    let systems = scenario.model.systems().to_vec();
    let id = crate::recording_id(&scenario.name, options.seed);
    let mut recorder = crate::Recorder::to_file(save, &id)?;
    transport.subscribe("system/*/estimates")?;
    transport.subscribe("sim/truth")?;
    transport.subscribe("app/decision")?;
    transport.subscribe("sim/end")?;
    // Declared last: a peer that has heard this role knows every subscription above.
    transport.subscribe("hello/*")?;
    let mut mail = Mailbox::new(transport, settings.clone());
    announce(&mut mail, "recorder", &scenario, |m, _| {
        has(m, "sim/truth") || has(m, "sim/end")
    })?;
    // The truth of the last ticks by step: the estimates of a tick are placed at its time.
    let mut truths: BTreeMap<u64, TruthMsg> = BTreeMap::new();
    let mut waiting: Vec<(String, EstimatesMsg)> = Vec::new();
    let mut heard = Instant::now();
    loop {
        let mut any = false;
        while let Some(truth) = mail.take::<TruthMsg>("sim/truth") {
            any = true;
            recorder.set_time_secs(truth.t_secs);
            for (frame, pose) in frames.iter().zip(&truth.truth) {
                if let Some(pose) = pose {
                    recorder.log_axes(&entity_path(&["world", "truth", frame]), pose, 0.1);
                }
            }
            truths.insert(truth.step, truth);
            while truths.len() > 1000 {
                truths.pop_first();
            }
        }
        for system in &systems {
            while let Some(e) = mail.take::<EstimatesMsg>(&format!("system/{system}/estimates")) {
                any = true;
                waiting.push((system.clone(), e));
            }
        }
        // Estimates wait for their tick's truth (another publisher's: it may come later).
        let newest = truths.last_key_value().map_or(0, |(step, _)| *step);
        let ready: Vec<(String, EstimatesMsg)>;
        (ready, waiting) = waiting.into_iter().partition(|(_, e)| e.step <= newest);
        for (system, e) in ready {
            let Some(truth) = truths.get(&e.step) else {
                continue; // a tick whose truth never came (lost, free-running)
            };
            recorder.set_time_secs(truth.t_secs);
            for ((frame, estimate), real) in frames.iter().zip(&e.estimates).zip(&truth.truth) {
                let Some(estimate) = estimate else { continue };
                recorder.log_axes(&entity_path(&["world", &system, frame]), estimate, 0.1);
                if let Some(real) = real {
                    let error = (estimate.translation.vector - real.translation.vector).norm();
                    recorder.log_scalar(&entity_path(&["errors", &system, frame]), error);
                }
            }
        }
        while let Some(d) = mail.take::<DecisionMsg>("app/decision") {
            any = true;
            if !d.changes.is_empty() {
                recorder.set_time_secs(d.t_secs);
                for (k, change) in d.changes.iter().enumerate() {
                    let text = format!(
                        "#{} at {:.3} s: {change:?}",
                        d.first_seq + k as u64,
                        d.t_secs
                    );
                    recorder.log_text("log/topology", "INFO", &text);
                }
            }
        }
        if has(&mail, "sim/end") {
            break;
        }
        if any {
            heard = Instant::now();
        } else if heard.elapsed().as_secs_f64() > settings.peer_timeout_secs {
            bail!(
                "recorder: the run has been silent for {} s",
                settings.peer_timeout_secs
            );
        }
        mail.pump(Duration::from_millis(20), None)?;
    }
    recorder.finish()?;
    Ok(mail.figures.clone())
}
