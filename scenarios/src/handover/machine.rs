//! The application's side of the handover: its phases and the state it keeps between control
//! ticks. It decides on the systems' [`Report`]s only — it reads no view and no simulator —
//! makes every topology change of the common model, and tells the systems where the handover
//! is ([`Task`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use worldmodel::PlacementDof;

use super::HandoverConfig;
use super::protocol::{Event, ModelChange, Report, Task};

/// Where the application is in the handover.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// Waiting for the views: each robot's base pose and arm angles.
    #[default]
    Start,
    /// The giver drives to the pick-up pose by the baton.
    Approach,
    /// The giver's gripper goes to the pre-grasp point in front of the baton.
    Reach,
    /// The gripper moves in around the baton.
    Insert,
    /// The gripper closes; then the grasp topology change.
    Close,
    /// The baton is lifted.
    Lift,
    /// The baton is carried to the giver's side; the receiver readies its arm.
    Carry,
    /// Both robots drive to the starts of the lanes they planned.
    Align,
    /// Both robots drive along their lanes towards each other.
    Cruise,
    /// The receiver's gripper waits at its pre-grasp point by the handover point.
    Engage,
    /// The receiver moves in.
    ReceiverInsert,
    /// The receiver closes; then its placement is added.
    ReceiverClose,
    /// The giver opens; then its placement is removed.
    Release,
    /// The giver backs off.
    Retract,
    /// Arms still; both drive on until they are apart.
    Depart,
    /// The handover is complete; the bases stand.
    Done,
    /// The application gave up ([`Machine::failure`] says why).
    Failed,
}

impl Phase {
    /// The phase's name in failure reasons.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Start => "start",
            Phase::Approach => "approach",
            Phase::Reach => "reach",
            Phase::Insert => "insert",
            Phase::Close => "close",
            Phase::Lift => "lift",
            Phase::Carry => "carry",
            Phase::Align => "align",
            Phase::Cruise => "cruise",
            Phase::Engage => "engage",
            Phase::ReceiverInsert => "receiver insert",
            Phase::ReceiverClose => "receiver close",
            Phase::Release => "release",
            Phase::Retract => "retract",
            Phase::Depart => "depart",
            Phase::Done => "done",
            Phase::Failed => "failed",
        }
    }

    /// Whether the robots drive in this phase (its timeout is the drive timeout).
    pub fn drives(self) -> bool {
        matches!(
            self,
            Phase::Approach | Phase::Align | Phase::Cruise | Phase::Depart
        )
    }

    /// Whether the run is over for the robots (they stand).
    pub fn is_final(self) -> bool {
        matches!(self, Phase::Done | Phase::Failed)
    }
}

/// Where the application is, for whoever ends the run and judges it (the simulation's side).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The current phase.
    pub phase: Phase,
    /// Why the application gave up, once it has.
    pub failure: Option<String>,
    /// When it reached [`Phase::Done`] or [`Phase::Failed`], s.
    pub finished_secs: Option<f64>,
    /// It completed the handover (both topology changes).
    pub handed_over: bool,
}

impl Progress {
    /// Whether the run can end: `settle_secs` after success, at once after a failure.
    pub fn finished(&self, app: &HandoverConfig, t: f64) -> bool {
        match (self.phase, self.finished_secs) {
            (Phase::Failed, Some(_)) => true,
            (_, Some(s)) => t - s >= app.settle_secs,
            _ => false,
        }
    }
}

/// A grasp that misses this many times fails the run.
const GRASP_TRIES: u32 = 3;

/// The state of the application between control ticks.
#[derive(Clone, Debug)]
pub struct Machine {
    /// The current phase.
    pub phase: Phase,
    /// When it was entered, s.
    pub entered_secs: f64,
    /// Why the application gave up (`phase: cause`), once it has.
    pub failure: Option<String>,
    /// When the application reached [`Phase::Done`] or [`Phase::Failed`], s.
    pub finished_secs: Option<f64>,
    /// The application completed the handover (both topology changes).
    pub handed_over: bool,
    missing_since: Option<f64>,
    /// Missed grasps so far, per role (`giver`, `receiver`).
    retries: Vec<(&'static str, u32)>,
    /// Height of the baton's bottom (its frame's origin) above the floor by the plan: 0
    /// standing, the giver's grasp height less `grasp_height_m` once lifted, m. The laser
    /// measures the pole where its plane cuts it; this gives the detection its height.
    pub baton_bottom_m: f64,
    /// The arm mounts' gap along the lanes as the receiver's view last told it, and when.
    last_gap: Option<(f64, f64)>,
    /// The giver's grasp point in its base frame, as it last reported it.
    giver_grasp_in_base: Option<Vector3<f64>>,
}

impl Default for Machine {
    fn default() -> Self {
        Self {
            phase: Phase::Start,
            entered_secs: 0.0,
            failure: None,
            finished_secs: None,
            handed_over: false,
            missing_since: None,
            retries: Vec::new(),
            last_gap: None,
            baton_bottom_m: 0.0,
            giver_grasp_in_base: None,
        }
    }
}

/// What one application tick decided besides its new state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Decision {
    /// Topology changes of the common model, in order.
    pub changes: Vec<ModelChange>,
    /// The same, as text for the topology log.
    pub notes: Vec<String>,
}

impl Machine {
    fn enter(&mut self, phase: Phase, t: f64) {
        tracing::debug!("{t:7.3} s  {} -> {}", self.phase.name(), phase.name());
        self.phase = phase;
        self.entered_secs = t;
        self.missing_since = None;
        if phase.is_final() {
            self.finished_secs = Some(t);
        }
    }

    fn fail(&mut self, t: f64, cause: &str) {
        let reason = format!("{}: {cause}", self.phase.name());
        tracing::debug!("{t:7.3} s  FAILED {reason}");
        self.failure = Some(reason);
        self.enter(Phase::Failed, t);
    }

    /// Something the phase needs is missing from a view this tick: wait, and fail once it
    /// has been missing for `lost_track_secs`.
    fn missing(&mut self, app: &HandoverConfig, t: f64, cause: &str) {
        let since = *self.missing_since.get_or_insert(t);
        if t - since > app.lost_track_secs {
            self.fail(t, cause);
        }
    }

    /// A grasp by the robot in `role` missed (its system opened the gripper): back to
    /// `phase`, or fail the run after [`GRASP_TRIES`] misses of that role.
    fn retry(&mut self, role: &'static str, phase: Phase, t: f64) {
        let misses = match self.retries.iter_mut().find(|(r, _)| *r == role) {
            Some((_, n)) => {
                *n += 1;
                *n
            }
            None => {
                self.retries.push((role, 1));
                1
            }
        };
        if misses >= GRASP_TRIES {
            self.fail(
                t,
                &format!("the {role}'s fingers missed the baton {misses} times"),
            );
        } else {
            self.enter(phase, t);
        }
    }

    /// Where it is, for the simulation's side.
    pub fn progress(&self) -> Progress {
        Progress {
            phase: self.phase,
            failure: self.failure.clone(),
            finished_secs: self.finished_secs,
            handed_over: self.handed_over,
        }
    }

    /// What the systems need to know until the next tick.
    pub fn task(&self) -> Task {
        Task {
            phase: self.phase,
            entered_secs: self.entered_secs,
            giver_grasp_in_base: self.giver_grasp_in_base,
            last_gap: self.last_gap,
            baton_bottom_m: self.baton_bottom_m,
            handed_over: self.handed_over,
        }
    }

    /// One application tick at `t` on every robot's report of this tick (`giver` and
    /// `receiver` index the application's robots): the phase changes and the topology changes
    /// of the common model.
    pub fn tick(
        &mut self,
        app: &HandoverConfig,
        (g, r): (usize, usize),
        reports: &[Report],
        t: f64,
    ) -> Decision {
        let mut decision = Decision::default();
        if self.phase.is_final() {
            return decision;
        }
        let since = t - self.entered_secs;
        let timeout = if self.phase.drives() {
            app.drive_timeout_secs
        } else {
            app.phase_timeout_secs
        };
        if since > timeout {
            self.fail(t, &format!("timeout after {since:.1} s"));
            return decision;
        }
        let report = |i: usize| reports.iter().find(|rep| rep.robot == i);
        let event = |i: usize| report(i).and_then(|rep| rep.event.clone());
        if let Some(grasp) = report(g).and_then(|rep| rep.grasp_in_base) {
            self.giver_grasp_in_base = Some(grasp);
        }
        if let Some(bottom) = report(g).and_then(|rep| rep.baton_bottom_m) {
            self.baton_bottom_m = bottom;
        }
        for rep in reports {
            if let Some(Event::Failed(cause)) = &rep.event {
                self.fail(t, cause);
                return decision;
            }
        }
        let missing = [g, r]
            .iter()
            .find_map(|&i| report(i).and_then(|rep| rep.missing.clone()));
        match self.phase {
            Phase::Start if missing.is_none() => self.enter(Phase::Approach, t),
            Phase::Approach if event(g) == Some(Event::AtPickup) => self.enter(Phase::Reach, t),
            Phase::Reach if event(g) == Some(Event::AtPregrasp) => self.enter(Phase::Insert, t),
            Phase::Insert if event(g) == Some(Event::Closing) => self.enter(Phase::Close, t),
            Phase::Close => match event(g) {
                Some(Event::Missed) => self.retry("giver", Phase::Reach, t),
                Some(Event::Holding { prior }) => {
                    let gripper = &app.robots[g].gripper;
                    decision.changes.push(ModelChange::Remove {
                        from: app.origin.clone(),
                        to: app.baton.clone(),
                    });
                    decision.changes.push(grasp(app, gripper, prior));
                    decision.notes.push(format!(
                        "grasp: removed placement {} -> {}, added placement {} -> {}",
                        app.origin, app.baton, gripper, app.baton
                    ));
                    self.enter(Phase::Lift, t);
                }
                _ => {}
            },
            Phase::Lift if event(g) == Some(Event::Lifted) => self.enter(Phase::Carry, t),
            Phase::Carry => {
                let ready: Vec<_> = [g, r]
                    .iter()
                    .map(|&i| match event(i) {
                        Some(Event::CarryReady { planned }) => Some(planned),
                        _ => None,
                    })
                    .collect();
                if ready.iter().all(Option::is_some) {
                    if ready.iter().all(|p| *p == Some(true)) {
                        self.enter(Phase::Align, t);
                    } else {
                        self.missing(
                            app,
                            t,
                            "a view cannot tell the other robot to plan the lanes",
                        );
                        return decision;
                    }
                }
            }
            Phase::Align if [g, r].iter().all(|&i| event(i) == Some(Event::Aligned)) => {
                self.enter(Phase::Cruise, t);
            }
            Phase::Cruise | Phase::Depart => {
                // The gap of the arm mounts as the receiver's view has it; while the view
                // cannot tell it (the giver's pose stale), the plan: both drive their lanes
                // towards each other at the cruise speed.
                let gap = match report(r).and_then(|rep| rep.gap) {
                    Some(gap) => {
                        self.last_gap = Some((gap, t));
                        Some(gap)
                    }
                    None => self.task().gap_by_plan(app.cruise_speed_mps, t),
                };
                if gap.is_none() {
                    self.missing(app, t, "the receiver's view lost the giver");
                    return decision;
                }
                if self.phase == Phase::Depart {
                    if gap.is_some_and(|along| along.abs() > app.depart_distance_m) {
                        self.enter(Phase::Done, t);
                    }
                } else if gap.is_some_and(|along| along.abs() < app.engage_distance_m) {
                    self.enter(Phase::Engage, t);
                }
            }
            Phase::Engage if since > 0.6 => self.enter(Phase::ReceiverInsert, t),
            Phase::ReceiverInsert if event(r) == Some(Event::Closing) => {
                self.enter(Phase::ReceiverClose, t);
            }
            Phase::ReceiverClose => match event(r) {
                Some(Event::Missed) => self.retry("receiver", Phase::Engage, t),
                Some(Event::Holding { prior }) => {
                    let gripper = &app.robots[r].gripper;
                    decision.changes.push(grasp(app, gripper, prior));
                    decision.notes.push(format!(
                        "handover: added placement {gripper} -> {}",
                        app.baton
                    ));
                    self.enter(Phase::Release, t);
                }
                _ => {}
            },
            Phase::Release if event(g) == Some(Event::Open) => {
                let gripper = &app.robots[g].gripper;
                decision.changes.push(ModelChange::Remove {
                    from: gripper.clone(),
                    to: app.baton.clone(),
                });
                decision.notes.push(format!(
                    "handover: removed placement {gripper} -> {}",
                    app.baton
                ));
                self.handed_over = true;
                self.enter(Phase::Retract, t);
            }
            // The giver is clear of the baton: the arms stop where they are.
            Phase::Retract if since > 0.6 => self.enter(Phase::Depart, t),
            _ => {}
        }
        match missing {
            Some(cause) if !self.phase.is_final() => self.missing(app, t, &cause),
            Some(_) => {}
            None => self.missing_since = None,
        }
        decision
    }
}

/// The grasp Placement `gripper → baton`, its prior as the grip gave it and as certain as
/// `grasp_prior_std` says (the default, 10 m / 1 rad, is a Placement nothing is known of).
fn grasp(app: &HandoverConfig, gripper: &str, prior: Option<worldmodel::Pose>) -> ModelChange {
    ModelChange::AddPlacement {
        from: gripper.to_string(),
        to: app.baton.clone(),
        dof: PlacementDof::Full,
        prior,
        prior_std: app.grasp_prior_std.to_vec(),
    }
}
