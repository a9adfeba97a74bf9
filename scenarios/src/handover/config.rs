//! The `[application]` table of a handover scenario file.

use serde::Deserialize;

use crate::config_check::{Checker, MAX_DURATION_SECS};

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
    /// The pole detection on each laser scan (`[application.pole_detection]`).
    pub pole_detection: worldmodel::PoleDetectionConfig,
    /// The robots' arm (`[application.arm]`).
    pub arm: ArmSpec,
}

/// What the application knows of its robots' arm (the youBot's: both robots have one).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    /// Each joint's limits from the base, `[lower, upper]`, rad: the inverse kinematics keeps
    /// within them.
    pub joint_limits_rad: Vec<[f64; 2]>,
}

/// Largest distance, speed, gain or time of `[application]` accepted (m, m/s, 1/s, s).
const MAX_VALUE: f64 = 1e6;

impl HandoverConfig {
    /// Parses the `[application]` table of a scenario file and checks every number (finite,
    /// in range) and the robot names; errors name `file:line:column` and the key.
    ///
    /// # Example
    /// ```
    /// let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml");
    /// let text = std::fs::read_to_string(path)?.replace("lift_m = 0.05", "lift_m = nan");
    /// let err = scenarios::HandoverConfig::from_toml_str(&text, "h.toml").unwrap_err();
    /// assert!(err.to_string().starts_with("h.toml:573:10: application.lift_m"), "{err}");
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_toml_str(text: &str, file: &str) -> anyhow::Result<Self> {
        let config: Self = crate::config_check::application_table(text, file)?;
        config.validate(&Checker { text, file })?;
        Ok(config)
    }

    fn validate(&self, c: &Checker<'_>) -> anyhow::Result<()> {
        c.positive("duration_secs", self.duration_secs, MAX_DURATION_SECS)?;
        let positive = [
            ("control_rate_hz", self.control_rate_hz),
            ("baton_diameter_m", self.baton_diameter_m),
            ("pickup_reach_m", self.pickup_reach_m),
            ("grasp_height_m", self.grasp_height_m),
            ("receiver_grasp_height_m", self.receiver_grasp_height_m),
            ("lift_m", self.lift_m),
            ("pregrasp_offset_m", self.pregrasp_offset_m),
            ("insert_speed_mps", self.insert_speed_mps),
            ("reach_speed_mps", self.reach_speed_mps),
            ("approach_speed_mps", self.approach_speed_mps),
            ("cruise_speed_mps", self.cruise_speed_mps),
            ("engage_distance_m", self.engage_distance_m),
            ("handover_gate_m", self.handover_gate_m),
            ("track_gate_m", self.track_gate_m),
            ("insert_tolerance_m", self.insert_tolerance_m),
            ("depart_distance_m", self.depart_distance_m),
            ("gripper_open_m", self.gripper_open_m),
            ("position_gain_per_s", self.position_gain_per_s),
            ("yaw_gain_per_s", self.yaw_gain_per_s),
            ("lane_half_length_m", self.lane_half_length_m),
            ("clearance_m", self.clearance_m),
            ("phase_timeout_secs", self.phase_timeout_secs),
            ("drive_timeout_secs", self.drive_timeout_secs),
            ("lost_track_secs", self.lost_track_secs),
            ("settle_secs", self.settle_secs),
        ];
        for (key, value) in positive {
            c.positive(key, value, MAX_VALUE)?;
        }
        let non_negative = [
            ("retract_m", self.retract_m),
            ("gripper_closed_m", self.gripper_closed_m),
            ("close_wait_secs", self.close_wait_secs),
            ("release_wait_secs", self.release_wait_secs),
        ];
        for (key, value) in non_negative {
            c.in_range(key, value, 0.0, MAX_VALUE)?;
        }
        c.in_range(
            "carry_lateral_m",
            self.carry_lateral_m,
            -MAX_VALUE,
            MAX_VALUE,
        )?;
        for (i, s) in self.grasp_prior_std.iter().enumerate() {
            c.positive(&format!("grasp_prior_std[{i}]"), *s, MAX_VALUE)?;
        }
        let p = &self.pole_detection;
        c.positive(
            "pole_detection.search_radius_m",
            p.search_radius_m,
            MAX_VALUE,
        )?;
        c.positive("pole_detection.cluster_gap_m", p.cluster_gap_m, MAX_VALUE)?;
        c.in_range(
            "pole_detection.width_tolerance_m",
            p.width_tolerance_m,
            0.0,
            MAX_VALUE,
        )?;
        if p.min_points == 0 {
            return Err(c.refuse("pole_detection.min_points", "must be at least 1"));
        }
        for (i, [lower, upper]) in self.arm.joint_limits_rad.iter().enumerate() {
            let key = format!("arm.joint_limits_rad[{i}]");
            c.in_range(&key, *lower, -MAX_VALUE, MAX_VALUE)?;
            c.in_range(&key, *upper, -MAX_VALUE, MAX_VALUE)?;
            if lower >= upper {
                return Err(c.refuse(
                    &key,
                    format!("the lower limit {lower} rad must be below the upper {upper} rad"),
                ));
            }
        }
        if self.gripper_closed_m >= self.gripper_open_m {
            return Err(c.refuse(
                "gripper_closed_m",
                format!(
                    "{} m must be below gripper_open_m ({} m)",
                    self.gripper_closed_m, self.gripper_open_m
                ),
            ));
        }
        for (i, r) in self.robots.iter().enumerate() {
            if self.robots[..i].iter().any(|o| o.name == r.name) {
                return Err(c.refuse(
                    &format!("robots[{i}].name"),
                    format!("robot `{}` is listed twice", r.name),
                ));
            }
        }
        for (key, name) in [("giver", &self.giver), ("receiver", &self.receiver)] {
            if !self.robots.iter().any(|r| &r.name == name) {
                return Err(c.refuse(key, format!("robot `{name}` is not in application.robots")));
            }
        }
        if self.giver == self.receiver {
            return Err(c.refuse(
                "receiver",
                "the handover needs two robots: giver and receiver must differ",
            ));
        }
        Ok(())
    }

    /// Checks the table against the rest of the file: every frame and sensor it names is in
    /// the `[model]`, every robot in `[sim]`, the control rate at most the physics rate, the
    /// open gripper within its stroke. Warns (once) of a sensor latency longer than the run.
    ///
    /// # Errors
    /// The first name or value refused, with `file:line:column` and the key.
    pub fn check_against(
        &self,
        model: &worldmodel::Model,
        sim: &sim::SimConfig,
        text: &str,
        file: &str,
    ) -> anyhow::Result<()> {
        let c = Checker { text, file };
        let frame = |key: &str, name: &str| -> anyhow::Result<()> {
            match model.frame(name) {
                Ok(_) => Ok(()),
                Err(_) => Err(c.refuse(key, format!("`{name}` is not a frame of [model]"))),
            }
        };
        frame("origin", &self.origin)?;
        frame("baton", &self.baton)?;
        for (i, r) in self.robots.iter().enumerate() {
            let p = format!("robots[{i}]");
            for (key, name) in [
                ("base", &r.base),
                ("start", &r.start),
                ("gripper", &r.gripper),
                ("sensor", &r.sensor),
            ] {
                frame(&format!("{p}.{key}"), name)?;
            }
            let receives = model
                .observation_of(&r.laser)
                .ok()
                .and_then(|id| model.observation(id))
                .is_some_and(|o| !o.systems.is_empty());
            if !receives {
                return Err(c.refuse(
                    &format!("{p}.laser"),
                    format!(
                        "`{}` is not a sensor of [model] that a system receives",
                        r.laser
                    ),
                ));
            }
            if !sim.robots.iter().any(|s| s.robot_name() == r.name) {
                return Err(c.refuse(
                    &format!("{p}.name"),
                    format!("`{}` is not a robot of [sim]", r.name),
                ));
            }
        }
        c.at_most_physics_rate("control_rate_hz", self.control_rate_hz, sim)?;
        let opening_m = sim.gripper_opening_m();
        if self.gripper_open_m > opening_m {
            return Err(c.refuse(
                "gripper_open_m",
                format!(
                    "{} m is wider than the gripper opens ({opening_m} m, [sim] stroke)",
                    self.gripper_open_m
                ),
            ));
        }
        c.warn_of_latencies(sim, self.duration_secs);
        Ok(())
    }

    /// The robot of a name.
    pub fn robot(&self, name: &str) -> Option<&RobotSpec> {
        self.robots.iter().find(|r| r.name == name)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    const SHIPPED: &str = include_str!("../../../assets/handover.toml");

    /// `text` with the one occurrence of `from` after `after` replaced by `to` (a missed
    /// edit fails the test).
    fn edited(text: &str, after: &str, from: &str, to: &str) -> String {
        let start = text.find(after).unwrap();
        let at = start + text[start..].find(from).unwrap();
        format!("{}{to}{}", &text[..at], &text[at + from.len()..])
    }

    /// How the whole load refuses `text`, the message.
    fn refusal(text: &str) -> Option<String> {
        let model = worldmodel::parse_model(text, "h.toml").unwrap();
        let sim = sim::SimConfig::from_toml_str_checked(text, "h.toml").unwrap();
        HandoverConfig::from_toml_str(text, "h.toml")
            .and_then(|app| app.check_against(&model, &sim, text, "h.toml"))
            .err()
            .map(|e| e.to_string())
    }

    /// Issue 20: the application reads no `[sim]` table (on a real robot there is none):
    /// the shipped file with every `[sim…]` table cut out still gives its configuration and
    /// every system's control, with the arm limits and the pole detection of
    /// `[application]`.
    #[test]
    fn the_application_builds_every_system_without_sim() {
        let mut in_sim = false;
        let without_sim: String = SHIPPED
            .lines()
            .filter(|line| {
                let header = line.trim_start();
                if header.starts_with('[') {
                    in_sim = header.starts_with("[sim") || header.starts_with("[[sim");
                }
                !in_sim
            })
            .map(|line| format!("{line}\n"))
            .collect();
        let sim_header = |l: &str| l.starts_with("[sim") || l.starts_with("[[sim");
        assert!(SHIPPED.lines().filter(|l| sim_header(l)).count() > 10);
        assert!(!without_sim.lines().any(sim_header));
        let app = HandoverConfig::from_toml_str(&without_sim, "h.toml").unwrap();
        let model = worldmodel::parse_model(&without_sim, "h.toml").unwrap();
        assert_eq!(app.arm.joint_limits_rad[2], [-2.6180, 2.5482]);
        assert_eq!(app.pole_detection.min_points, 2);
        for system in model.systems() {
            let node = super::super::system::SystemNode::new(system, &app, &model).unwrap();
            assert_eq!(node.system(), system);
        }
        // An arm of four joints in the application, five in the model: refused, named.
        let four = without_sim.replace(", [-2.9234, 2.9234]]", "]");
        let app = HandoverConfig::from_toml_str(&four, "h.toml").unwrap();
        let err = super::super::system::SystemNode::new("youbot_a", &app, &model)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("joint_limits_rad lists 4 joints") && err.contains("has 5"),
            "{err}"
        );
    }

    #[test]
    fn the_shipped_application_passes_every_check() {
        let model = worldmodel::parse_model(SHIPPED, "h.toml").unwrap();
        let sim = sim::SimConfig::from_toml_str_checked(SHIPPED, "h.toml").unwrap();
        let app = HandoverConfig::from_toml_str(SHIPPED, "h.toml").unwrap();
        app.check_against(&model, &sim, SHIPPED, "h.toml").unwrap();
    }

    #[test]
    fn each_refusal_names_the_key_and_its_position() {
        let app = "\n[application]\n";
        // (what is edited, into what, the message's start: line:column of the value)
        let cases = [
            (
                "lift_m = 0.05",
                "lift_m = nan",
                "h.toml:573:10: application.lift_m",
            ),
            (
                "lift_m = 0.05",
                "lift_m = -0.05",
                "h.toml:573:10: application.lift_m",
            ),
            (
                "duration_secs = 45.0",
                "duration_secs = 1e12",
                "h.toml:563:17: application.duration_secs",
            ),
            (
                "retract_m = 0.15",
                "retract_m = inf",
                "h.toml:578:13: application.retract_m",
            ),
            (
                "carry_lateral_m = 0.35",
                "carry_lateral_m = nan",
                "h.toml:574:19: application.carry_lateral_m",
            ),
            (
                "gripper_closed_m = 0.0",
                "gripper_closed_m = 0.05",
                "h.toml:588:20: application.gripper_closed_m",
            ),
            (
                "[0.01, 0.01, 0.01, 0.05",
                "[0.01, 0.0, 0.01, 0.05",
                "h.toml:585:26: application.grasp_prior_std[1]",
            ),
            (
                "receiver = \"youbot_b\"",
                "receiver = \"youbot_a\"",
                "h.toml:569:12: application.receiver",
            ),
            (
                "receiver = \"youbot_b\"",
                "receiver = \"youbot_c\"",
                "h.toml:569:12: application.receiver",
            ),
            // Names resolved against the model and the simulation.
            (
                "origin = \"Origin\"",
                "origin = \"Orgin\"",
                "h.toml:565:10: application.origin",
            ),
            (
                "start = \"Start Position B\"",
                "start = \"Start Position C\"",
                "h.toml:611:9: application.robots[1].start",
            ),
            (
                "laser = \"laser_a\"",
                "laser = \"laser_x\"",
                "h.toml:606:9: application.robots[0].laser",
            ),
            (
                "sensor = \"Sensor A\"",
                "sensor = \"Sensor Z\"",
                "h.toml:605:10: application.robots[0].sensor",
            ),
            // Against the simulation: 1000 Hz control on a 100 Hz physics step; an opening
            // wider than the 4 cm stroke.
            (
                "control_rate_hz = 20.0",
                "control_rate_hz = 1000.0",
                "h.toml:564:19: application.control_rate_hz",
            ),
            (
                "gripper_open_m = 0.04",
                "gripper_open_m = 0.06",
                "h.toml:587:18: application.gripper_open_m",
            ),
            // The application's own processing steps and arm (issue 20: not from [sim]).
            (
                "min_points = 2",
                "min_points = 0",
                "h.toml:622:14: application.pole_detection.min_points",
            ),
            (
                "cluster_gap_m = 0.03 ",
                "cluster_gap_m = -0.03 ",
                "h.toml:620:17: application.pole_detection.cluster_gap_m",
            ),
            (
                "[-1.1345, 1.5708]",
                "[1.5708, -1.1345]",
                "h.toml:625:40: application.arm.joint_limits_rad[1]",
            ),
        ];
        for (from, to, start) in cases {
            let text = edited(SHIPPED, app, from, to);
            let message = refusal(&text);
            assert!(
                message.as_ref().is_some_and(|m| m.starts_with(start)),
                "{from} -> {to}: {message:?}"
            );
        }
    }
}
