//! What a system tells its robot's actuators: commands as values ("deciding apart from
//! acting"). A control step fills a [`Commands`]; the simulation (in process, or the `sim`
//! role of a distributed run) applies them before its next step.

use serde::{Deserialize, Serialize};

/// One actuator command of one robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// The base's body twist: `vx_mps`, `vy_mps` (base frame) and `wz_radps`.
    BaseTwist {
        /// Forward speed, m/s.
        vx_mps: f64,
        /// Leftward speed, m/s.
        vy_mps: f64,
        /// Turn rate about z, rad/s.
        wz_radps: f64,
    },
    /// The arm servos' targets, rad.
    ArmTargets {
        /// One target per joint, from the base.
        angles_rad: [f64; sim::ARM_JOINT_COUNT],
    },
    /// The gripper's target opening (distance between the finger pads), m.
    Gripper {
        /// The opening, m.
        width_m: f64,
    },
}

/// A command for the robot at `robot` (its index in `[application.robots]`: the
/// application addresses its robots, the simulation's driver finds its own).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Actuation {
    /// The robot's index in `[application.robots]`.
    pub robot: usize,
    /// What it is told.
    pub command: Command,
}

/// The commands of one control step, in the order they were decided (a later command of the
/// same kind for the same robot overrides an earlier one when applied).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Commands(pub Vec<Actuation>);

impl Commands {
    /// Commands the base twist of `robot`.
    pub fn set_base_twist(&mut self, robot: usize, vx_mps: f64, vy_mps: f64, wz_radps: f64) {
        self.push(
            robot,
            Command::BaseTwist {
                vx_mps,
                vy_mps,
                wz_radps,
            },
        );
    }

    /// Commands the arm servo targets of `robot`.
    pub fn set_arm_targets(&mut self, robot: usize, angles_rad: [f64; sim::ARM_JOINT_COUNT]) {
        self.push(robot, Command::ArmTargets { angles_rad });
    }

    /// Commands the gripper opening of `robot`.
    pub fn set_gripper(&mut self, robot: usize, width_m: f64) {
        self.push(robot, Command::Gripper { width_m });
    }

    fn push(&mut self, robot: usize, command: Command) {
        self.0.push(Actuation { robot, command });
    }

    /// Applies every command to the simulation, in order, and empties the list;
    /// `sim_index(i)` is the simulation's index of the application's robot `i`.
    ///
    /// # Errors
    /// A robot the application does not have; the first command the simulation refuses (a
    /// non-finite value).
    pub fn apply_to(
        &mut self,
        sim: &mut sim::World,
        sim_index: impl Fn(usize) -> Option<usize>,
    ) -> anyhow::Result<()> {
        for Actuation { robot, command } in self.0.drain(..) {
            let robot = sim_index(robot).ok_or_else(|| {
                anyhow::anyhow!("a command for robot #{robot}, which the application does not have")
            })?;
            match command {
                Command::BaseTwist {
                    vx_mps,
                    vy_mps,
                    wz_radps,
                } => sim.set_base_twist(robot, vx_mps, vy_mps, wz_radps)?,
                Command::ArmTargets { angles_rad } => sim.set_arm_targets(robot, angles_rad)?,
                Command::Gripper { width_m } => sim.set_gripper(robot, width_m)?,
            }
        }
        Ok(())
    }
}
