//! The `[sim]` table of a scenario file.

mod pose;
mod robot;
mod sensor;
mod timing;
mod toml_error;
mod validate;

use serde::Deserialize;

pub use pose::PoseConfig;
pub use robot::{
    ArmConfig, BaseConfig, GripperConfig, JointConfig, RobotConfig, RobotFrames, WheelConfig,
    YoubotConfig,
};
pub use sensor::{
    ArmEncoderConfig, CompassConfig, GripperEncoderConfig, LaserConfig, OdometryConfig,
    RangingConfig, SenderConfig, ViconConfig, ViconMarkerConfig,
};
pub use timing::TimingConfig;
pub use worldmodel::PoleDetectionConfig;

use crate::{Error, Result};

/// Everything the simulator needs, read from the `[sim]` table of a scenario file.
///
/// Other top-level tables (`[model]`, `[application]`, ...) belong to other crates and are
/// ignored here; inside `[sim]` unknown keys are errors.
///
/// # Example
/// ```
/// let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml"))?;
/// let config = sim::SimConfig::from_toml_str(&text, "handover.toml")?;
/// config.validate()?;
/// assert_eq!(config.robots.len(), 2);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of every random generator (each sensor derives its own from it and its id).
    #[serde(default)]
    pub seed: u64,
    /// Physics step, seconds (e.g. 1/120), in [1e-4, 0.02]: from 10 kHz (a 45 s handover is
    /// 450 000 steps) to 50 Hz (the explicit traction forces and the 5 mm finger clearance
    /// need finer). Every sensor's `rate_hz` is at most `1/dt_secs`: a sensor reads the
    /// simulated state, which changes only at steps.
    pub dt_secs: f64,
    /// Gravity, m/s², pointing down −z (default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_mps2: f64,
    /// Velocity iterations of Rapier's solver (default 4).
    #[serde(default = "default_solver_iterations")]
    pub solver_iterations: usize,
    /// Rapier may reuse a contact pair's points while the pair moved less than this
    /// (m; default 0.001, 0 disables). Rapier's own default (5 cm) is far coarser than the
    /// 5 mm between open fingers and the baton: stale contacts would knock it over.
    #[serde(default = "default_contact_recycle_distance")]
    pub contact_recycle_distance_m: f64,
    /// The fixed frames. `[sim.frames]`.
    pub frames: FramesConfig,
    /// The floor. `[sim.ground]`.
    pub ground: GroundConfig,
    /// The baton. `[sim.baton]`.
    pub baton: BatonConfig,
    /// The robot model. `[sim.youbot]`.
    pub youbot: YoubotConfig,
    /// The robots. `[[sim.robots]]`.
    pub robots: Vec<RobotConfig>,
    /// Motion capture. `[sim.vicon]` (optional).
    #[serde(default)]
    pub vicon: Option<ViconConfig>,
    /// Radio ranging. `[[sim.ranging]]` (optional).
    #[serde(default)]
    pub ranging: Vec<RangingConfig>,
}

fn default_gravity() -> f64 {
    9.81
}

fn default_contact_recycle_distance() -> f64 {
    0.001
}

fn default_solver_iterations() -> usize {
    4
}

/// Names of the fixed frames (`[sim.frames]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesConfig {
    /// The room frame all ground truth is given in, e.g. `Origin` (REP 105: `map`).
    pub origin: String,
    /// The frame Vicon reports in, e.g. `Tracking Origin`.
    pub tracking_origin: String,
    /// Pose of the tracking origin in Origin.
    pub tracking_origin_in_origin: PoseConfig,
}

/// The floor: the half-space z ≤ 0 of Origin.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundConfig {
    /// Friction coefficient between floor and baton (the bases do not touch the floor).
    pub friction: f64,
}

/// The baton: a dynamic cylinder. Its frame has its origin at the bottom centre of the pole
/// and z along the pole axis.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatonConfig {
    /// Frame name, e.g. `Baton`.
    pub frame: String,
    /// Diameter, m (about 0.03).
    pub diameter_m: f64,
    /// Length, m (about 0.5).
    pub length_m: f64,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Friction coefficient.
    pub friction: f64,
    /// Restitution coefficient (default 0).
    #[serde(default)]
    pub restitution: f64,
    /// Initial pose of the baton frame in Origin (z = 0 and no tilt: standing on the floor).
    pub pose_in_origin: PoseConfig,
    /// [`crate::World::baton_on_floor`] tolerance, m (default 0.01).
    #[serde(default = "default_floor_tolerance")]
    pub floor_tolerance_m: f64,
}

fn default_floor_tolerance() -> f64 {
    0.01
}

/// The document shape: only `[sim]` is read, every other top-level table is ignored.
#[derive(Deserialize)]
struct Document {
    sim: SimConfig,
}

impl SimConfig {
    /// Parses the `[sim]` table of a whole scenario document.
    ///
    /// The whole text is parsed so that errors point at the right line and column of the
    /// file; `file_name` only labels them. Does not validate: call [`SimConfig::validate`]
    /// (or [`crate::World::new`], which does).
    ///
    /// # Errors
    /// [`Error::Toml`] naming `file_name:line:column` and the key.
    pub fn from_toml_str(text: &str, file_name: &str) -> Result<SimConfig> {
        toml::from_str::<Document>(text)
            .map(|d| d.sim)
            .map_err(|e| toml_error::to_error(&e, text, file_name))
    }

    /// Parses the `[sim]` table ([`SimConfig::from_toml_str`]) and validates it: a refused
    /// value comes back as [`Error::InFile`], naming `file_name:line:column` of the value in
    /// `text` (or of the table that lacks it) and the parameter.
    ///
    /// # Example
    /// ```
    /// let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml");
    /// let text = std::fs::read_to_string(path)?.replace("dt_secs = 0.01 ", "dt_secs = 1.0 ");
    /// let err = sim::SimConfig::from_toml_str_checked(&text, "h.toml").unwrap_err();
    /// assert!(err.to_string().starts_with("h.toml:9:11: invalid parameter `sim.dt_secs`"), "{err}");
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    ///
    /// # Errors
    /// [`Error::Toml`] if the text does not parse, [`Error::InFile`] if a value is refused.
    pub fn from_toml_str_checked(text: &str, file_name: &str) -> Result<SimConfig> {
        let config = Self::from_toml_str(text, file_name)?;
        config.validate_in(text, file_name)?;
        Ok(config)
    }

    /// [`SimConfig::validate`], with a refused parameter located in `text`, the document
    /// this configuration was read from ([`Error::InFile`]).
    ///
    /// # Errors
    /// The first problem found, as [`Error::InFile`] around the typed error.
    pub fn validate_in(&self, text: &str, file_name: &str) -> Result<()> {
        self.validate()
            .map_err(|error| error.located_in(text, file_name))
    }

    /// Reads and parses a scenario file (see [`SimConfig::from_toml_str`]).
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be read, [`Error::Toml`] if it does not parse.
    pub fn from_file(path: impl AsRef<std::path::Path>) -> Result<SimConfig> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            file: file.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &file)
    }

    /// Checks every parameter: finite, positive where it must be, frame and system names
    /// that exist, ids that are unique, a baton that fits the gripper.
    ///
    /// # Errors
    /// The first problem found, as a typed [`Error`] naming the parameter.
    pub fn validate(&self) -> Result<()> {
        validate::validate(self)
    }

    /// Largest gripper opening, m (two finger strokes).
    pub fn gripper_opening_m(&self) -> f64 {
        2.0 * self.youbot.gripper.stroke_m
    }

    /// Every sensor's timing with the dotted path of its table (`sim.robots[0].laser.timing`,
    /// `sim.vicon.timing`, `sim.ranging[0].timing`).
    pub fn timings(&self) -> Vec<(String, &TimingConfig)> {
        let mut out = Vec::new();
        for (i, r) in self.robots.iter().enumerate() {
            let sensors = [
                ("odometry", r.odometry.as_ref().map(|o| &o.timing)),
                ("laser", r.laser.as_ref().map(|l| &l.timing)),
                ("arm_encoders", r.arm_encoders.as_ref().map(|a| &a.timing)),
                (
                    "gripper_encoder",
                    r.gripper_encoder.as_ref().map(|g| &g.timing),
                ),
                ("compass", r.compass.as_ref().map(|c| &c.timing)),
            ];
            for (name, timing) in sensors {
                if let Some(t) = timing {
                    out.push((format!("sim.robots[{i}].{name}.timing"), t));
                }
            }
        }
        if let Some(v) = &self.vicon {
            out.push(("sim.vicon.timing".to_string(), &v.timing));
        }
        for (i, r) in self.ranging.iter().enumerate() {
            out.push((format!("sim.ranging[{i}].timing"), &r.timing));
        }
        out
    }

    /// Every `(sensor, system)` pair the simulation delivers data for: each robot's own
    /// sensors to its system (a laser's scans, which the application turns into pole
    /// detections, included), shared arm encoders to the systems they are shared with, each
    /// Vicon marker to every receiver, each ranging sender to its system.
    pub fn deliveries(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        for r in &self.robots {
            let own = |out: &mut Vec<(String, String)>, sensor: &str| {
                out.push((sensor.to_string(), r.system.clone()));
            };
            if let Some(o) = &r.odometry {
                own(&mut out, &o.sensor);
            }
            if let Some(l) = &r.laser {
                own(&mut out, &l.sensor);
            }
            if let Some(c) = &r.compass {
                own(&mut out, &c.sensor);
            }
            if let Some(g) = &r.gripper_encoder {
                for s in &g.sensors {
                    own(&mut out, s);
                }
            }
            if let Some(a) = &r.arm_encoders {
                for s in &a.sensors {
                    own(&mut out, s);
                    for other in &a.shared_with {
                        out.push((s.clone(), other.clone()));
                    }
                }
            }
        }
        if let Some(v) = &self.vicon {
            for m in &v.markers {
                for receiver in &v.receivers {
                    out.push((m.sensor.clone(), receiver.clone()));
                }
            }
        }
        for r in &self.ranging {
            for s in &r.senders {
                out.push((s.sensor.clone(), r.system.clone()));
            }
        }
        out
    }
}
