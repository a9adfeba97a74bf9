//! One system of the handover (paper §3 Fig. 2): its own view of the common model fed by its
//! own sensors, the application's processing step on its laser scans (the pole detection),
//! and the control of its own robots. In one process every system works on its view of one
//! shared [`World`]; in a distributed run each system process holds a `World` of its own and
//! only its own view gets data. The same code runs in both.

use anyhow::Context as _;
use nalgebra::Vector3;
use worldmodel::{Error as ModelError, Measurement, Pose, Sample, World};

use super::control::{Robot, handover_point};
use super::protocol::{Report, Task};
use super::roles::{self, Cast};
use super::{Commands, HandoverConfig};

/// A system: which robots it drives, and its copy of every robot's description (the other
/// robots for queries of its own view only).
#[derive(Debug)]
pub struct SystemNode {
    system: String,
    robots: Vec<Robot>,
    mine: Vec<usize>,
    roles: (usize, usize),
    task: Task,
}

/// A scan's processing step: which robot's laser it was and where the pole detection put
/// the baton's frame origin in the Sensor frame (`None`: nothing pole-like where the view
/// expects it).
#[derive(Debug)]
pub struct ScanResult {
    /// The robot whose laser it was (application index).
    pub robot: usize,
    /// The detection, as pushed to the view.
    pub detection: Option<Vector3<f64>>,
    /// The sample pushed (for the sensor log).
    pub sample: Option<Sample>,
}

impl SystemNode {
    /// The system `system` of the application `app` on `model` (it reads nothing of
    /// `[sim]`: on a real robot there is none).
    ///
    /// # Errors
    /// A robot of `app` that the model does not describe.
    pub fn new(
        system: &str,
        app: &HandoverConfig,
        model: &worldmodel::Model,
    ) -> anyhow::Result<Self> {
        let robots = app
            .robots
            .iter()
            .enumerate()
            .map(|(i, spec)| Robot::new(spec.clone(), i, model, app))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let index_of = |name: &str, role: &str| {
            robots
                .iter()
                .position(|r| r.spec.name == name)
                .with_context(|| format!("the {role} `{name}` is not among the robots"))
        };
        let roles = (
            index_of(&app.giver, "giver")?,
            index_of(&app.receiver, "receiver")?,
        );
        let mine = (0..robots.len())
            .filter(|&i| robots[i].system == system)
            .collect();
        Ok(Self {
            system: system.to_string(),
            robots,
            mine,
            roles,
            task: Task::default(),
        })
    }

    /// The system's id.
    pub fn system(&self) -> &str {
        &self.system
    }

    /// The robots it drives (application indices).
    pub fn mine(&self) -> &[usize] {
        &self.mine
    }

    /// Robot `i` as this system knows it.
    pub fn robot(&self, i: usize) -> Option<&Robot> {
        self.robots.get(i)
    }

    /// Gives the view a sample of one of its sensors.
    ///
    /// # Errors
    /// The view refuses it for another reason than its age (a bug in the sensors).
    pub fn ingest(&self, world: &mut World, sample: Sample) -> anyhow::Result<()> {
        match world.push_sample(&self.system, sample) {
            // Vicon over WiFi arrives out of order at times: the cycle estimator keeps only
            // the newest sample of a sensor.
            Ok(()) | Err(ModelError::StaleSample { .. }) => Ok(()),
            Err(e) => Err(e).context("a simulated sample was refused"),
        }
    }

    /// The application's processing step on a scan of one of its robots' lasers (paper
    /// §6.1): the pole searched around where the view expects the baton; a detection becomes
    /// a position sample of the laser's observation. `None` when the scan is of no robot it
    /// drives.
    ///
    /// # Errors
    /// The view refuses the detection for another reason than its age.
    pub fn scan(
        &mut self,
        world: &mut World,
        app: &HandoverConfig,
        scan: &worldmodel::LaserScan,
    ) -> anyhow::Result<Option<ScanResult>> {
        let pole_detection = &app.pole_detection;
        let mid = handover_point(world, app, &self.robots, &self.system);
        let task = &self.task;
        let Some(robot) = self
            .mine
            .iter()
            .copied()
            .find(|&i| self.robots[i].spec.laser == scan.sensor)
        else {
            return Ok(None);
        };
        let r = &mut self.robots[robot];
        let search = r.baton_search(
            world,
            app,
            mid,
            scan.stamp_secs,
            pole_detection.search_radius_m,
            // The giver has no use for the baton once it gave it: it only keeps a track.
            !(task.handed_over && r.spec.name == app.giver),
        );
        // Where the baton should be out of the scanner's field of view, a pole-like cluster
        // is something else (an arm link beside it).
        let search = search.filter(|(expected, _)| scan.covers_bearing_of(expected));
        let detection = search.and_then(|(expected, radius_m)| {
            let params = worldmodel::PoleDetectionConfig {
                search_radius_m: radius_m,
                ..pole_detection.clone()
            };
            worldmodel::detect_pole(scan, &expected, app.baton_diameter_m, &params)
        });
        let detection = detection.map(|c| r.baton_origin_in_sensor(world, &c, task.baton_bottom_m));
        let mut pushed = None;
        if let Some(centre) = detection {
            let sample = Sample::new(
                scan.stamp_secs,
                scan.sensor.as_str(),
                Measurement::Position(centre),
            );
            match world.push_sample(&self.system, sample.clone()) {
                Ok(()) => r.accept_detection(world, scan.stamp_secs, &centre),
                Err(ModelError::StaleSample { .. }) => {}
                Err(e) => return Err(e).context("a pole detection was refused"),
            }
            pushed = Some(sample);
        }
        Ok(Some(ScanResult {
            robot,
            detection,
            sample: pushed,
        }))
    }

    /// One control tick at `t` of every robot it drives, from its view and the last task:
    /// their commands into `out`, their reports.
    ///
    /// # Errors
    /// Only a bug: a command the controllers cannot form.
    pub fn tick(
        &mut self,
        world: &World,
        app: &HandoverConfig,
        t: f64,
        out: &mut Commands,
    ) -> anyhow::Result<Vec<Report>> {
        let mut cast = Cast {
            robots: &mut self.robots,
            giver: self.roles.0,
            receiver: self.roles.1,
        };
        self.mine
            .iter()
            .map(|&me| roles::step(app, world, &mut cast, me, &self.task, t, out))
            .collect()
    }

    /// Takes the application's task for the coming ticks.
    pub fn follow(&mut self, task: Task) {
        self.task = task;
    }

    /// Its view's estimate of each of `frames` in `app.origin` (`None` where it has none):
    /// what the metrics compare with ground truth.
    pub fn estimates(
        &self,
        world: &World,
        app: &HandoverConfig,
        frames: &[String],
    ) -> Vec<Option<Pose>> {
        let model = world.model();
        let (Ok(origin), Ok(view)) = (model.frame(&app.origin), world.view(&self.system)) else {
            return vec![None; frames.len()];
        };
        frames
            .iter()
            .map(|frame| {
                let f = model.frame(frame).ok()?;
                view.pose(model, origin, f).ok()
            })
            .collect()
    }
}
