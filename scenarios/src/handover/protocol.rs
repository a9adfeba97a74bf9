//! What the handover's roles tell each other, as values (paper §3 Fig. 2): the application's
//! [`Task`] to every system, each system's [`Report`] back, and the topology changes of the
//! common logical model ([`ModelChange`]). In one process they are passed by value; in a
//! distributed run the transport carries them.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use worldmodel::{Model, PlacementDof, Pose, RelationKind, RelationNoise, World};

use super::machine::Phase;

/// The application's word to the systems, valid from the control tick it was decided at
/// until the next: where the handover is and what the systems need of each other.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// The current phase.
    pub phase: Phase,
    /// When it was entered, s (application time).
    pub entered_secs: f64,
    /// The giver's grasp point in its base frame, as it reported it: the carrying height the
    /// receiver readies its arm at.
    pub giver_grasp_in_base: Option<Vector3<f64>>,
    /// The arm mounts' gap along the lanes as the receiver's view last told it, and when.
    pub last_gap: Option<(f64, f64)>,
    /// Height of the baton's bottom above the floor by the plan (the giver's lift), m: the
    /// pole detections' height.
    pub baton_bottom_m: f64,
    /// The application completed the handover (both topology changes).
    pub handed_over: bool,
}

impl Default for Task {
    fn default() -> Self {
        Self {
            phase: Phase::Start,
            entered_secs: 0.0,
            giver_grasp_in_base: None,
            last_gap: None,
            baton_bottom_m: 0.0,
            handed_over: false,
        }
    }
}

impl Task {
    /// Seconds since the phase was entered, at `t`.
    pub fn since(&self, t: f64) -> f64 {
        t - self.entered_secs
    }

    /// The arm mounts' gap at `t` by the plan: the last gap the receiver's view told, the
    /// robots closing it at twice the cruise speed since.
    pub fn gap_by_plan(&self, cruise_speed_mps: f64, t: f64) -> Option<f64> {
        self.last_gap
            .map(|(gap, at)| gap - 2.0 * cruise_speed_mps * (t - at))
    }
}

/// What a robot's control step saw that the application decides on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Event {
    /// The giver stands settled at its pick-up pose and sees the baton.
    AtPickup,
    /// The giver's gripper reached the pre-grasp point.
    AtPregrasp,
    /// The gripper reached the grasp point and was told to close.
    Closing,
    /// The closing gripper missed the baton (and was told to open).
    Missed,
    /// Both fingers hold the baton: the grasp Placement's prior (gripper → baton) from the
    /// grip, or none when the view cannot tell it.
    Holding {
        /// The prior of the Placement the grasp adds.
        prior: Option<Pose>,
    },
    /// The giver lifted the baton.
    Lifted,
    /// The arm stands where the carry phase wants it; `planned`: the view planned the lanes.
    CarryReady {
        /// The view could plan the lanes.
        planned: bool,
    },
    /// The robot stands at the start of its lane and sees the other at the start of its own.
    Aligned,
    /// The giver's fingers are open wide of the baton.
    Open,
    /// Something the robot needs is gone for good: the run fails with this cause.
    Failed(String),
}

/// One robot's report after a control step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The robot's index in the application's robot list.
    pub robot: usize,
    /// What it saw, for a phase change.
    pub event: Option<Event>,
    /// What it needs and its view lacks this tick (the run fails once something has been
    /// missing for `lost_track_secs`).
    pub missing: Option<String>,
    /// The arm mounts' gap along its heading, per its view (the receiver, while driving).
    pub gap: Option<f64>,
    /// Its grasp point in its base frame (the giver, once it has one).
    pub grasp_in_base: Option<Vector3<f64>>,
    /// The baton's bottom above the floor by its lift (the giver, while lifting), m.
    pub baton_bottom_m: Option<f64>,
}

impl Report {
    /// An empty report of `robot`.
    pub fn new(robot: usize) -> Self {
        Self {
            robot,
            event: None,
            missing: None,
            gap: None,
            grasp_in_base: None,
            baton_bottom_m: None,
        }
    }
}

/// One topology change of the common logical model, with its whole content.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ModelChange {
    /// The logical relation between `from` and `to` is removed.
    Remove {
        /// Its parent frame.
        from: String,
        /// Its child frame.
        to: String,
    },
    /// A Placement `from → to` is added.
    AddPlacement {
        /// Its parent frame.
        from: String,
        /// Its child frame.
        to: String,
        /// Planar or full.
        dof: PlacementDof,
        /// Its prior, if any.
        prior: Option<Pose>,
        /// Std dev of its prior per state variable (the UKF's), empty for the default.
        prior_std: Vec<f64>,
    },
}

impl ModelChange {
    /// Applies the change the application made at `t_secs` to `world`'s model (every view
    /// follows; a view whose samples have passed `t_secs` starts it there, see
    /// [`World::remove_relation_at`]).
    ///
    /// # Errors
    /// The model refuses it (an unknown frame, a relation that is not there, a duplicate);
    /// the model is left as it was.
    pub fn apply(&self, world: &mut World, t_secs: f64) -> worldmodel::Result<()> {
        match self {
            ModelChange::Remove { from, to } => world.remove_relation_at(from, to, t_secs),
            ModelChange::AddPlacement { from, to, .. } => {
                let (kind, noise) = self.placement();
                world
                    .add_relation_with_noise_at(from, to, kind, noise, t_secs)
                    .map(|_| ())
            }
        }
    }

    /// Applies the change to a model alone (the application's common model, no views).
    ///
    /// # Errors
    /// As [`Self::apply`].
    pub fn apply_to_model(&self, model: &mut Model) -> worldmodel::Result<()> {
        match self {
            ModelChange::Remove { from, to } => model.remove_relation(from, to).map(|_| ()),
            ModelChange::AddPlacement { from, to, .. } => {
                let (kind, noise) = self.placement();
                model
                    .add_relation_with_noise(from, to, kind, Some(noise))
                    .map(|_| ())
            }
        }
    }

    /// The relation kind and noise of an added Placement (a removal: a planar one, unused).
    fn placement(&self) -> (RelationKind, RelationNoise) {
        let (dof, prior, prior_std) = match self {
            ModelChange::AddPlacement {
                dof,
                prior,
                prior_std,
                ..
            } => (*dof, *prior, prior_std.as_slice()),
            ModelChange::Remove { .. } => (PlacementDof::Planar, None, &[][..]),
        };
        let kind = RelationKind::Placement { dof, prior };
        let default = RelationNoise::default_for(&kind);
        let noise = RelationNoise {
            prior_std: if prior_std.is_empty() {
                default.prior_std.clone()
            } else {
                prior_std.to_vec()
            },
            ..default
        };
        (kind, noise)
    }
}
