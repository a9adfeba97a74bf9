//! Rerun recording of a run: ground truth, each view's estimates, sensor data, the logical
//! model as a graph, error scalars and a text log, on the timeline `sim_time`, with a layout
//! (blueprint) of its own.
//!
//! A [`Recorder`] is a no-op when it is [`Recorder::disabled`] or when `scenarios` is built
//! without the `rerun` feature; the API is the same either way, so the application logs
//! unconditionally. It logs through the Rerun SDK's standard `RecordingStream`.
//!
//! # Entity paths
//!
//! | path | archetypes | meaning |
//! |---|---|---|
//! | `world` | ViewCoordinates (static) | the world frame: right-handed, z up (REP 103) |
//! | `world/truth/...` | Transform3D, shapes | ground truth from the simulation, nested as the frames are (robot → arm joints → gripper → fingers) |
//! | `world/<view>/...` | Transform3D, shapes | the estimates of world view `<view>`, translucent in the view's colour |
//! | `world/<view>/laser/points` | Points3D | the view's latest laser scan, points in world coordinates |
//! | `world/<view>/laser/detection` | Points3D | the view's pole detections, in world coordinates |
//! | `model/graph` | GraphNodes, GraphEdges | the common logical model: frames and relations by kind |
//! | `errors/<view>/<frame>` | Scalars | position error of the view's estimate of `<frame>` against what it stands for, metres |
//! | `drift/<view>/<frame>` | Scalars | odometry drift: distance of the true odometry frame from the true start pose, metres |
//! | `log/topology` | TextLog | topology changes of the logical model |
//!
//! Build these paths with [`entity_path`]; a part that is not a plain identifier (a frame
//! called `Start Position`) has every character other than ASCII letters, digits, `_`, `-`
//! and `.` replaced by `_`.
//!
//! A pose logged at a path places the entity relative to its parent path (Rerun's
//! transform hierarchy); shapes are logged in the entity's own coordinates.
//!
//! # Layout
//!
//! [`Recorder::send_layout`] sends the blueprint (the same for a file and for a spawned
//! viewer): one large 3D view of `world`, beside it the model graph and the topology log;
//! below, one plot per view of `errors/<view>` (one line per frame) and the drift plot; the
//! time panel on `sim_time`.
//!
//! # Reproducibility
//!
//! The recording id is derived from the scenario and the seed ([`recording_id`]) and the
//! wall-clock `log_time` timeline is never written, so two recordings of the same run hold
//! the same content ([`read_rrd`] decodes a file; compare [`RrdContents::recording`]). The
//! bytes differ (row and chunk ids, batching), and so does the blueprint's random id.
//!
//! # Cost
//!
//! Poses, scalars, boxes and points logged over time wait in memory and go out as one chunk
//! per entity (a chunk holds one entity): for a file per 600 s of simulation time (a whole
//! handover run, at its end), for a viewer per 10 s. The SDK's file sink costs mostly per
//! chunk (an Arrow schema each, a row of the footer's manifest), not per row.

#[cfg(feature = "rerun")]
mod inspect;
#[cfg(feature = "rerun")]
mod sdk;

#[cfg(feature = "rerun")]
pub use inspect::{Cell, RrdContents, StoreContents, read_rrd};

use std::path::Path;

use nalgebra::Isometry3;

/// The Rerun application id of every recording of this project.
pub const APPLICATION_ID: &str = "consistent_world_models";

/// The name of the timeline of simulation time, in seconds (a Rerun duration timeline).
pub const SIM_TIMELINE: &str = "sim_time";

/// What the layout (blueprint) of a recording shows beyond the 3D world, the model graph and
/// the topology log.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Layout {
    /// The world views (system names), one error plot each (`errors/<view>`).
    pub views: Vec<String>,
    /// Whether to show the odometry drift plot (`drift`).
    pub drift_plot: bool,
}

/// The recording id of the run of `scenario` (a short name such as the scenario file's stem)
/// with `seed`, the same for the same scenario and seed.
///
/// ```
/// assert_eq!(scenarios::recording_id("handover", Some(7)), "handover-seed-7");
/// assert_eq!(scenarios::recording_id("handover", None), "handover-seed-default");
/// ```
pub fn recording_id(scenario: &str, seed: Option<u64>) -> String {
    match seed {
        Some(seed) => format!("{scenario}-seed-{seed}"),
        None => format!("{scenario}-seed-default"),
    }
}

/// Joins `parts` into an entity path, replacing in each part every character other than
/// ASCII letters, digits, `_`, `-` and `.` by `_` (so a frame name is one path part).
///
/// ```
/// assert_eq!(scenarios::entity_path(&["world", "truth", "Start Position"]), "world/truth/Start_Position");
/// ```
pub fn entity_path(parts: &[&str]) -> String {
    parts
        .iter()
        .map(|part| {
            part.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("/")
}

/// Where a run's visualisation goes: nowhere, an `.rrd` file, or a spawned Rerun viewer.
///
/// Logging calls never fail: the first error is kept and returned by [`Recorder::flush`] or
/// [`Recorder::finish`]. Poses are `world_from_frame` isometries in metres and radians;
/// they are converted to Rerun's `f32` types here.
pub struct Recorder {
    #[cfg(feature = "rerun")]
    stream: Option<sdk::Stream>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("enabled", &self.is_enabled())
            .finish()
    }
}

impl Recorder {
    /// A recorder that records nothing.
    pub fn disabled() -> Self {
        Self {
            #[cfg(feature = "rerun")]
            stream: None,
        }
    }

    /// A recorder writing the recording `recording_id` (see [`recording_id`]) to the `.rrd`
    /// file at `path`, which is complete once the recorder is finished or dropped.
    ///
    /// Fails if the file cannot be created, or if `scenarios` was built without the `rerun`
    /// feature.
    pub fn to_file(path: impl AsRef<Path>, recording_id: &str) -> anyhow::Result<Self> {
        #[cfg(feature = "rerun")]
        {
            Ok(Self {
                stream: Some(sdk::Stream::to_file(path.as_ref(), recording_id)?),
            })
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = recording_id;
            anyhow::bail!(
                "cannot save {}: scenarios was built without the `rerun` feature",
                path.as_ref().display()
            )
        }
    }

    /// A recorder streaming the recording `recording_id` to a Rerun viewer, spawning one
    /// (the `rerun` executable on `PATH`, from `pip install rerun-sdk==0.36.3`) unless one
    /// already listens on the default port.
    ///
    /// Fails if no viewer can be spawned, or if `scenarios` was built without the `rerun`
    /// feature.
    pub fn spawn(recording_id: &str) -> anyhow::Result<Self> {
        #[cfg(feature = "rerun")]
        {
            Ok(Self {
                stream: Some(sdk::Stream::spawn(recording_id)?),
            })
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = recording_id;
            anyhow::bail!("cannot spawn a viewer: scenarios was built without the `rerun` feature")
        }
    }

    /// Whether anything is recorded.
    pub fn is_enabled(&self) -> bool {
        #[cfg(feature = "rerun")]
        {
            self.stream.is_some()
        }
        #[cfg(not(feature = "rerun"))]
        {
            false
        }
    }

    /// Sets the simulation time, in seconds, of everything logged from now on (timeline
    /// [`SIM_TIMELINE`]; 0 until first set). Times are kept to the nanosecond.
    pub fn set_time_secs(&mut self, t_secs: f64) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.set_time_secs(t_secs);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = t_secs;
    }

    /// Sends the layout (blueprint) of `layout` and makes it the active and default one, so
    /// a viewer opening the file shows it.
    pub fn send_layout(&mut self, layout: &Layout) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.send_layout(layout);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = layout;
    }

    /// While `is_static` is set, everything logged is static (timeless): shapes that never
    /// change.
    pub fn set_static(&mut self, is_static: bool) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.set_static(is_static);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = is_static;
    }

    /// Logs the pose `parent_from_child` and draws the frame as axes (red x, green y, blue
    /// z) of `length_m`.
    pub fn log_axes(&mut self, path: &str, parent_from_child: &Isometry3<f64>, length_m: f64) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_axes(path, parent_from_child, length_m);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, parent_from_child, length_m);
    }

    /// Logs solid boxes, each `(entity_from_box, half extents along its x, y, z in m)`, in
    /// one RGBA colour (alpha < 255: translucent).
    pub fn log_boxes(&mut self, path: &str, boxes: &[(Isometry3<f64>, [f64; 3])], color: [u8; 4]) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_boxes(path, boxes, color);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, boxes, color);
    }

    /// Logs solid cylinders, each `(entity_from_cylinder, radius m, length m)` with the axis
    /// along the cylinder's z and its centre at the origin, in one RGBA colour.
    pub fn log_cylinders(
        &mut self,
        path: &str,
        cylinders: &[(Isometry3<f64>, f64, f64)],
        color: [u8; 4],
    ) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_cylinders(path, cylinders, color);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, cylinders, color);
    }

    /// Logs solid capsules of `radius_m` from each segment's first point to its second (in
    /// the entity's coordinates, metres), in one RGBA colour: arm links.
    pub fn log_capsules(
        &mut self,
        path: &str,
        segments: &[([f64; 3], [f64; 3])],
        radius_m: f64,
        color: [u8; 4],
    ) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_capsules(path, segments, radius_m, color);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, segments, radius_m, color);
    }

    /// Logs the pose `parent_from_child` (a Transform3D: the entity at `path` relative to its
    /// parent entity; `world_from_frame` for a child of `world/<view>`).
    pub fn log_pose(&mut self, path: &str, parent_from_child: &Isometry3<f64>) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_pose(path, parent_from_child);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, parent_from_child);
    }

    /// Logs a box centred on the origin of the entity's frame, with half extents along its
    /// x, y, z axes in metres, and an RGBA colour.
    pub fn log_box(&mut self, path: &str, half_extents_m: [f64; 3], color: [u8; 4]) {
        self.log_boxes(path, &[(Isometry3::identity(), half_extents_m)], color);
    }

    /// Logs a cylinder centred on the origin of the entity's frame, its axis along the
    /// frame's z axis, with radius and total length in metres and an RGBA colour.
    pub fn log_cylinder(&mut self, path: &str, radius_m: f64, length_m: f64, color: [u8; 4]) {
        self.log_cylinders(path, &[(Isometry3::identity(), radius_m, length_m)], color);
    }

    /// Logs points (in the coordinates of the entity's parent frame, i.e. world coordinates
    /// for `world/<view>/laser/points`), all with one colour and radius in metres.
    pub fn log_points(&mut self, path: &str, points: &[[f64; 3]], color: [u8; 4], radius_m: f64) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_points(path, points, color, radius_m);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, points, color, radius_m);
    }

    /// Logs arrows from `origins` along `vectors` (pairwise; the shorter list decides the
    /// count), in the coordinates of the entity's parent frame, metres, one colour.
    pub fn log_arrows(
        &mut self,
        path: &str,
        origins: &[[f64; 3]],
        vectors: &[[f64; 3]],
        color: [u8; 4],
    ) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_arrows(path, origins, vectors, color);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, origins, vectors, color);
    }

    /// Logs the logical model as a directed graph: `nodes` are frame names, `edges` are
    /// `(from, to, kind)` relations.
    ///
    /// Rerun 0.36 graph edges carry neither colour nor label, so each relation is drawn as
    /// a small node labelled with its kind and coloured by it, with directed edges
    /// `from → relation → to`. The first word of the kind picks the colour (so
    /// `observation vicon_a` is an observation): `static` grey-blue, `dynamic` orange,
    /// `placement` green, `observation` purple, `estimate` blue, anything else grey. The
    /// whole graph is replaced at each call, so log it again after every topology change.
    pub fn log_graph(&mut self, path: &str, nodes: &[String], edges: &[(String, String, String)]) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_graph(path, nodes, edges);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, nodes, edges);
    }

    /// Logs one scalar value (a point of a time series) at `path`.
    pub fn log_scalar(&mut self, path: &str, value: f64) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_scalar(path, value);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, value);
    }

    /// Logs a line of text at `path` with a Rerun TextLog `level`: `"CRITICAL"`, `"ERROR"`,
    /// `"WARN"`, `"INFO"`, `"DEBUG"` or `"TRACE"` (the viewer shows other strings as given).
    pub fn log_text(&mut self, path: &str, level: &str, text: &str) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.log_text(path, level, text);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (path, level, text);
    }

    /// Sends everything logged so far to the file or viewer and waits (up to 30 s) until it
    /// is written. An error is kept for [`Recorder::finish`].
    pub fn flush(&mut self) {
        #[cfg(feature = "rerun")]
        if let Some(stream) = &mut self.stream {
            stream.flush();
        }
    }

    /// Flushes and closes the recording, returning the first error met since the recorder
    /// was made (a row that could not be logged, a flush that failed or timed out). An `.rrd`
    /// file is complete, footer included, when this returns; dropping the recorder closes it
    /// too, but without reporting errors.
    pub fn finish(self) -> anyhow::Result<()> {
        #[cfg(feature = "rerun")]
        if let Some(mut stream) = self.stream {
            stream.flush();
            let error = stream.take_error();
            drop(stream);
            return error.map_or(Ok(()), Err);
        }
        Ok(())
    }
}
