//! The `[application]` table of a handover scenario file.

use serde::Deserialize;

/// One robot as the application knows it: its name and the frames and sensor it uses. The
/// system whose view it acts on comes from the model (the system that receives its laser).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// The robot's own name (as the simulator or the real robot knows it).
    pub name: String,
    /// Base frame (REP 105 `base_link`).
    pub base: String,
    /// Start position frame (REP 105 `odom`).
    pub start: String,
    /// Gripper frame: grasp point between the fingertips, z = approach, fingers along ±y.
    pub gripper: String,
    /// Laser scanner frame.
    pub sensor: String,
    /// Laser sensor id (its scans feed the pole detection).
    pub laser: String,
}

/// Parameters of the handover application (paper §6.1). Distances in metres, times in
/// seconds, speeds in m/s.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandoverConfig {
    /// Simulated duration of a run.
    pub duration_secs: f64,
    /// Rate of the application's control loop.
    pub control_rate_hz: f64,
    /// The world frame.
    pub origin: String,
    /// The baton frame (bottom centre of the pole, z along it).
    pub baton: String,
    /// Baton diameter, for the pole detection.
    pub baton_diameter_m: f64,
    /// Robot (by name) that picks the baton up and gives it.
    pub giver: String,
    /// Robot (by name) that receives it.
    pub receiver: String,
    /// Horizontal distance from the arm base to the baton when picking it up.
    pub pickup_reach_m: f64,
    /// Height of the giver's grasp above the baton's bottom.
    pub grasp_height_m: f64,
    /// Height of the receiver's grasp above the baton's bottom.
    pub receiver_grasp_height_m: f64,
    /// How far the giver lifts the baton.
    pub lift_m: f64,
    /// How far to the giver's left (from its centre line) it carries the baton.
    pub carry_lateral_m: f64,
    /// How far before the grasp point the gripper waits before moving in.
    pub pregrasp_offset_m: f64,
    /// Speed of the gripper moving in from the pre-grasp point, along a straight line (a
    /// jump of the arm's target would swing the fingers through the baton in joint space).
    pub insert_speed_mps: f64,
    /// Speed of the gripper on its straight line to the pre-grasp point.
    pub reach_speed_mps: f64,
    /// How far a gripper backs off after letting go.
    pub retract_m: f64,
    /// Base speed limit while approaching the baton.
    pub approach_speed_mps: f64,
    /// Base speed while passing each other.
    pub cruise_speed_mps: f64,
    /// Distance of the arm bases along the path at which the receiver reaches in.
    pub engage_distance_m: f64,
    /// How far the receiver's laser may place the baton from the handover point (its view)
    /// for the receiver to aim at it instead of the handover point.
    pub handover_gate_m: f64,
    /// While a robot's laser tracks the baton, a pole detection counts only within this
    /// distance of the track (the pole detection's search radius serves to find it first).
    pub track_gate_m: f64,
    /// How close the receiver's gripper must be to its aim (its view) to close.
    pub insert_tolerance_m: f64,
    /// Std devs of a grasp Placement's prior `[x, y, z, rx, ry, rz]` (m, rad): how well the
    /// gripper's encoders and the commanded grasp tell where the baton sits in it (the UKF
    /// starts the new Placement's state there).
    pub grasp_prior_std: [f64; 6],
    /// Distance of the arm bases after the handover at which the arms stop.
    pub depart_distance_m: f64,
    /// Finger gap commanded to open.
    pub gripper_open_m: f64,
    /// Finger gap commanded to close.
    pub gripper_closed_m: f64,
    /// Time from the close command to the topology change (grasp assumed done).
    pub close_wait_secs: f64,
    /// Time from the giver's open command to its topology change.
    pub release_wait_secs: f64,
    /// Proportional gain of the base position controller.
    pub position_gain_per_s: f64,
    /// Proportional gain of the base heading controller.
    pub yaw_gain_per_s: f64,
    /// Half the length of the lanes the robots drive along to meet: each lane starts this far
    /// before the meeting point.
    pub lane_half_length_m: f64,
    /// Distance the base centres keep from the other robot and from the standing baton while
    /// driving (a path closer than this goes round).
    pub clearance_m: f64,
    /// Longest time an arm or gripper phase may take before the run fails.
    pub phase_timeout_secs: f64,
    /// Longest time a driving phase (approach, align, cruise) may take before the run fails.
    pub drive_timeout_secs: f64,
    /// Longest time a view may go without an estimate it needs before the run fails.
    pub lost_track_secs: f64,
    /// Simulated time the run goes on after the robots are apart (the baton must stay held).
    pub settle_secs: f64,
    /// The robots.
    pub robots: Vec<RobotSpec>,
}

#[derive(Deserialize)]
struct Document {
    application: HandoverConfig,
}

impl HandoverConfig {
    /// Parses the `[application]` table of a scenario file; errors name file:line:column.
    pub fn from_toml_str(text: &str, file: &str) -> anyhow::Result<Self> {
        let document: Document = toml::from_str(text).map_err(|e| {
            let (line, column) = worldmodel::line_column(text, e.span().map_or(0, |s| s.start));
            anyhow::anyhow!("{file}:{line}:{column}: {}", e.message().trim())
        })?;
        let config = document.application;
        config.validate(file)?;
        Ok(config)
    }

    fn validate(&self, file: &str) -> anyhow::Result<()> {
        let positive = [
            ("duration_secs", self.duration_secs),
            ("control_rate_hz", self.control_rate_hz),
            ("baton_diameter_m", self.baton_diameter_m),
            ("approach_speed_mps", self.approach_speed_mps),
            ("cruise_speed_mps", self.cruise_speed_mps),
            ("insert_speed_mps", self.insert_speed_mps),
            ("reach_speed_mps", self.reach_speed_mps),
            ("position_gain_per_s", self.position_gain_per_s),
            ("yaw_gain_per_s", self.yaw_gain_per_s),
            ("lane_half_length_m", self.lane_half_length_m),
            ("clearance_m", self.clearance_m),
            ("track_gate_m", self.track_gate_m),
            ("phase_timeout_secs", self.phase_timeout_secs),
            ("drive_timeout_secs", self.drive_timeout_secs),
            ("lost_track_secs", self.lost_track_secs),
            ("settle_secs", self.settle_secs),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                anyhow::bail!("{file}: application.{key} must be a positive number, not {value}");
            }
        }
        if let Some(s) = self
            .grasp_prior_std
            .iter()
            .find(|s| !(s.is_finite() && **s > 0.0))
        {
            anyhow::bail!("{file}: application.grasp_prior_std must be positive numbers, not {s}");
        }
        for name in [&self.giver, &self.receiver] {
            if !self.robots.iter().any(|r| &r.name == name) {
                anyhow::bail!("{file}: application: robot `{name}` is not in application.robots");
            }
        }
        if self.giver == self.receiver {
            anyhow::bail!("{file}: application.giver and application.receiver must differ");
        }
        Ok(())
    }

    /// The robot of a name.
    pub fn robot(&self, name: &str) -> Option<&RobotSpec> {
        self.robots.iter().find(|r| r.name == name)
    }
}
