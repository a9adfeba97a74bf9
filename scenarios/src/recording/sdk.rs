//! The Rerun side of [`super::Recorder`]: a standard [`RecordingStream`] (the SDK's own
//! batching, ids and sinks) writing to a file or a viewer.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::Duration;

use anyhow::Context as _;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rerun::blueprint::components::PlayState;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, GraphView, Horizontal, Spatial3DView,
    TextLogView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::{AsComponents, EntityPath, RecordingStream, RecordingStreamBuilder};

use super::{APPLICATION_ID, Layout, SIM_TIMELINE};

/// How long a flush waits for the file or the viewer.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(30);

/// How much simulation time of poses, scalars, boxes and points waits in [`Columns`] before it is
/// sent as one chunk per entity to a viewer, ns (it shows them that late).
const VIEWER_COLUMN_SPAN_NANOS: i64 = 10_000_000_000;

/// The same for a file, ns: a whole handover run (33.6 s) goes out as one chunk per entity at
/// the flush. The file sink's cost is mostly per chunk (an Arrow schema each, and a row of the
/// footer's manifest): ten-second chunks cost ≈ 0.1 G instructions more per handover run.
const FILE_COLUMN_SPAN_NANOS: i64 = 600_000_000_000;

/// An open Rerun recording.
pub(super) struct Stream {
    recording: RecordingStream,
    /// While set, rows are logged static (timeless).
    is_static: bool,
    /// The current time on [`SIM_TIMELINE`], ns.
    now_nanos: i64,
    /// The time last given to the SDK (which stamps the rows of `log`), ns; set only when a
    /// row is logged, since columns carry their own times.
    sdk_nanos: Option<i64>,
    /// How much simulation time the columns span before they are sent, ns.
    span_nanos: i64,
    columns: Columns,
    /// Paths whose axes (a static length) have been logged.
    axes_logged: BTreeSet<String>,
    first_error: Option<anyhow::Error>,
}

/// Poses, scalars, boxes and points logged over time, per entity, not yet sent (static rows go out
/// at once). They go out with
/// `send_columns`, one chunk per entity and span: a recorded frame logs some sixty poses,
/// and a row each through the SDK's batcher cost several times the simulation itself.
#[derive(Default)]
struct Columns {
    /// Time of the oldest value waiting, ns.
    since_nanos: Option<i64>,
    poses: BTreeMap<String, PoseColumn>,
    scalars: BTreeMap<String, (Vec<i64>, Vec<f64>)>,
    boxes: BTreeMap<String, BoxColumn>,
    points: BTreeMap<String, PointColumn>,
}

/// Points over time: a batch of `lengths[i]` points at `nanos[i]`.
#[derive(Default)]
struct PointColumn {
    nanos: Vec<i64>,
    lengths: Vec<usize>,
    positions: Vec<[f32; 3]>,
    colours: Vec<rerun::Color>,
    radii: Vec<f32>,
}

/// Solid boxes over time: a batch of `lengths[i]` boxes at `nanos[i]`, in `colours[i]`.
#[derive(Default)]
struct BoxColumn {
    nanos: Vec<i64>,
    lengths: Vec<usize>,
    centres: Vec<[f32; 3]>,
    half_sizes: Vec<[f32; 3]>,
    quaternions: Vec<rerun::Quaternion>,
    colours: Vec<rerun::Color>,
}

#[derive(Default)]
struct PoseColumn {
    nanos: Vec<i64>,
    translations: Vec<[f32; 3]>,
    quaternions: Vec<rerun::Quaternion>,
}

fn builder(recording_id: &str) -> RecordingStreamBuilder {
    RecordingStreamBuilder::new(APPLICATION_ID)
        // A given recording id: the SDK sends no properties (with a wall-clock start time) of
        // its own; `Stream::new` logs the name.
        .recording_id(recording_id)
        .enabled(true)
}

impl Stream {
    pub(super) fn to_file(path: &Path, recording_id: &str) -> anyhow::Result<Self> {
        let recording = builder(recording_id)
            .save(path)
            .with_context(|| format!("cannot create the recording {}", path.display()))?;
        Ok(Self::new(recording, recording_id, FILE_COLUMN_SPAN_NANOS))
    }

    pub(super) fn spawn(recording_id: &str) -> anyhow::Result<Self> {
        let recording = builder(recording_id).spawn().context(
            "cannot spawn the Rerun viewer (is `rerun` on PATH? pip install 'rerun-sdk==0.36.3')",
        )?;
        Ok(Self::new(recording, recording_id, VIEWER_COLUMN_SPAN_NANOS))
    }

    fn new(recording: RecordingStream, recording_id: &str, span_nanos: i64) -> Self {
        // Simulation time only: no wall-clock `log_time`, no `log_tick` counter.
        recording.set_log_time_enabled(false);
        recording.set_log_tick_enabled(false);
        let mut stream = Self {
            recording,
            is_static: false,
            now_nanos: 0,
            sdk_nanos: None,
            span_nanos,
            columns: Columns::default(),
            axes_logged: BTreeSet::new(),
            first_error: None,
        };
        stream.set_time_secs(0.0);
        stream.is_static = true;
        stream.log(
            EntityPath::properties(),
            &rerun::RecordingInfo::new().with_name(recording_id),
        );
        stream.log("world".into(), &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
        stream.is_static = false;
        stream
    }

    fn keep_error(&mut self, error: anyhow::Error) {
        if self.first_error.is_none() {
            self.first_error = Some(error);
        }
    }

    fn log(&mut self, path: EntityPath, archetype: &dyn AsComponents) {
        let result = if self.is_static {
            self.recording.log_static(path, archetype)
        } else {
            if self.sdk_nanos != Some(self.now_nanos) {
                self.sdk_nanos = Some(self.now_nanos);
                self.recording.set_time(
                    SIM_TIMELINE,
                    rerun::TimeCell::from_duration_nanos(self.now_nanos),
                );
            }
            self.recording.log(path, archetype)
        };
        if let Err(err) = result {
            self.keep_error(anyhow::Error::new(err).context("cannot log to the Rerun recording"));
        }
    }

    pub(super) fn set_static(&mut self, is_static: bool) {
        self.is_static = is_static;
    }

    pub(super) fn send_layout(&mut self, layout: &Layout) {
        let activation = BlueprintActivation {
            make_active: true,
            make_default: true,
        };
        if let Err(err) = blueprint(layout).send(&self.recording, activation) {
            self.keep_error(anyhow::Error::new(err).context("cannot send the Rerun blueprint"));
        }
    }

    pub(super) fn set_time_secs(&mut self, t_secs: f64) {
        let nanos = (t_secs * 1e9).round();
        // Clamped: i64::MIN is not a valid time.
        let nanos = nanos.clamp(-9.2e18, 9.2e18) as i64;
        self.now_nanos = nanos;
        if self
            .columns
            .since_nanos
            .is_some_and(|since| nanos.saturating_sub(since) >= self.span_nanos)
        {
            self.send_columns();
        }
    }

    fn mark_pending(&mut self) {
        if self.columns.since_nanos.is_none() {
            self.columns.since_nanos = Some(self.now_nanos);
        }
    }

    /// Sends the poses, scalars, boxes and points waiting in [`Columns`], one chunk per entity.
    fn send_columns(&mut self) {
        let columns = std::mem::take(&mut self.columns);
        for (path, c) in columns.poses {
            let cols = rerun::Transform3D::update_fields()
                .with_many_translation(c.translations)
                .with_many_quaternion(c.quaternions)
                .columns_of_unit_batches();
            self.send_chunk(&path, "poses", c.nanos, cols);
        }
        for (path, (nanos, values)) in columns.scalars {
            let cols = rerun::Scalars::new(values).columns_of_unit_batches();
            self.send_chunk(&path, "scalars", nanos, cols);
        }
        for (path, c) in columns.boxes {
            let rows = c.nanos.len();
            let shapes = rerun::Boxes3D::update_fields()
                .with_centers(c.centres)
                .with_half_sizes(c.half_sizes)
                .with_quaternions(c.quaternions)
                .columns(c.lengths);
            let styles = rerun::Boxes3D::update_fields()
                .with_colors(c.colours)
                .with_many_fill_mode(vec![rerun::components::FillMode::Solid; rows])
                .columns_of_unit_batches();
            let cols = shapes.and_then(|shapes| Ok(shapes.chain(styles?)));
            self.send_chunk(&path, "boxes", c.nanos, cols);
        }
        for (path, c) in columns.points {
            let positions = rerun::Points3D::update_fields()
                .with_positions(c.positions)
                .columns(c.lengths);
            let styles = rerun::Points3D::update_fields()
                .with_colors(c.colours)
                .with_radii(c.radii)
                .columns_of_unit_batches();
            let cols = positions.and_then(|positions| Ok(positions.chain(styles?)));
            self.send_chunk(&path, "points", c.nanos, cols);
        }
    }

    /// Sends one entity's columns as one chunk on the sim timeline; a failure is kept (the
    /// first one is reported by `finish`), naming what and where.
    fn send_chunk<C, E>(&mut self, path: &str, what: &str, nanos: Vec<i64>, cols: Result<C, E>)
    where
        C: IntoIterator<Item = rerun::SerializedComponentColumn>,
        E: std::error::Error + Send + Sync + 'static,
    {
        let time = rerun::TimeColumn::new_duration_nanos(SIM_TIMELINE, nanos);
        let result = cols.map_err(anyhow::Error::new).and_then(|cols| {
            self.recording
                .send_columns(path, [time], cols)
                .map_err(anyhow::Error::new)
        });
        if let Err(err) = result {
            self.keep_error(err.context(format!("cannot log the {what} of {path}")));
        }
    }

    pub(super) fn log_pose(&mut self, path: &str, parent_from_child: &Isometry3<f64>) {
        let (t, q) = split(parent_from_child);
        if self.is_static {
            let transform = rerun::Transform3D::from_translation(t).with_quaternion(q);
            self.log(path.into(), &transform);
            return;
        }
        self.mark_pending();
        let now = self.now_nanos;
        let column = match self.columns.poses.get_mut(path) {
            Some(column) => column,
            None => self.columns.poses.entry(path.to_string()).or_default(),
        };
        column.nanos.push(now);
        column.translations.push(t);
        column.quaternions.push(q);
    }

    pub(super) fn log_axes(
        &mut self,
        path: &str,
        parent_from_child: &Isometry3<f64>,
        length_m: f64,
    ) {
        self.log_pose(path, parent_from_child);
        // The length never changes: logged once, static.
        if !self.axes_logged.contains(path) {
            let was_static = std::mem::replace(&mut self.is_static, true);
            self.log(path.into(), &rerun::TransformAxes3D::new(length_m as f32));
            self.is_static = was_static;
            self.axes_logged.insert(path.to_string());
        }
    }

    pub(super) fn log_boxes(
        &mut self,
        path: &str,
        boxes: &[(Isometry3<f64>, [f64; 3])],
        color: [u8; 4],
    ) {
        if !self.is_static {
            self.mark_pending();
            let now = self.now_nanos;
            let column = match self.columns.boxes.get_mut(path) {
                Some(column) => column,
                None => self.columns.boxes.entry(path.to_string()).or_default(),
            };
            column.nanos.push(now);
            column.lengths.push(boxes.len());
            for (pose, half) in boxes {
                let (t, q) = split(pose);
                column.centres.push(t);
                column.quaternions.push(q);
                column.half_sizes.push(to_f32(*half));
            }
            column.colours.push(rerun::Color::from(color));
            return;
        }
        let (centres, rotations) = placements(boxes.iter().map(|(p, _)| p));
        let boxes = rerun::Boxes3D::from_centers_and_half_sizes(
            centres,
            boxes.iter().map(|(_, h)| to_f32(*h)),
        )
        .with_quaternions(rotations)
        .with_colors([rerun::Color::from(color)])
        .with_fill_mode(rerun::components::FillMode::Solid);
        self.log(path.into(), &boxes);
    }

    pub(super) fn log_cylinders(
        &mut self,
        path: &str,
        cylinders: &[(Isometry3<f64>, f64, f64)],
        color: [u8; 4],
    ) {
        let (centres, rotations) = placements(cylinders.iter().map(|(p, _, _)| p));
        let cylinders = rerun::Cylinders3D::from_lengths_and_radii(
            cylinders.iter().map(|(_, _, l)| *l as f32),
            cylinders.iter().map(|(_, r, _)| *r as f32),
        )
        .with_centers(centres)
        .with_quaternions(rotations)
        .with_colors([rerun::Color::from(color)])
        .with_fill_mode(rerun::components::FillMode::Solid);
        self.log(path.into(), &cylinders);
    }

    pub(super) fn log_capsules(
        &mut self,
        path: &str,
        segments: &[([f64; 3], [f64; 3])],
        radius_m: f64,
        color: [u8; 4],
    ) {
        let mut lengths = Vec::with_capacity(segments.len());
        let mut translations = Vec::with_capacity(segments.len());
        let mut rotations = Vec::with_capacity(segments.len());
        for (from, to) in segments {
            let from = Vector3::from(*from);
            let direction = Vector3::from(*to) - from;
            let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &direction)
                .unwrap_or_else(|| {
                    if direction.z < 0.0 {
                        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                    } else {
                        UnitQuaternion::identity()
                    }
                });
            lengths.push(direction.norm() as f32);
            translations.push(to_f32(from.into()));
            rotations.push(quaternion(&rotation));
        }
        let radii = vec![radius_m as f32; lengths.len()];
        let capsules = rerun::Capsules3D::from_lengths_and_radii(lengths, radii)
            .with_translations(translations)
            .with_quaternions(rotations)
            .with_colors([rerun::Color::from(color)])
            .with_fill_mode(rerun::components::FillMode::Solid);
        self.log(path.into(), &capsules);
    }

    pub(super) fn log_points(
        &mut self,
        path: &str,
        points: &[[f64; 3]],
        color: [u8; 4],
        radius_m: f64,
    ) {
        if !self.is_static {
            self.mark_pending();
            let now = self.now_nanos;
            let column = match self.columns.points.get_mut(path) {
                Some(column) => column,
                None => self.columns.points.entry(path.to_string()).or_default(),
            };
            column.nanos.push(now);
            column.lengths.push(points.len());
            column.positions.extend(points.iter().copied().map(to_f32));
            column.colours.push(rerun::Color::from(color));
            column.radii.push(radius_m as f32);
            return;
        }
        let positions: Vec<[f32; 3]> = points.iter().copied().map(to_f32).collect();
        let points = rerun::Points3D::new(positions)
            .with_colors([rerun::Color::from(color)])
            .with_radii([radius_m as f32]);
        self.log(path.into(), &points);
    }

    pub(super) fn log_arrows(
        &mut self,
        path: &str,
        origins: &[[f64; 3]],
        vectors: &[[f64; 3]],
        color: [u8; 4],
    ) {
        let count = origins.len().min(vectors.len());
        let origins: Vec<[f32; 3]> = origins[..count].iter().copied().map(to_f32).collect();
        let vectors: Vec<[f32; 3]> = vectors[..count].iter().copied().map(to_f32).collect();
        let arrows = rerun::Arrows3D::from_vectors(vectors)
            .with_origins(origins)
            .with_colors([rerun::Color::from(color)]);
        self.log(path.into(), &arrows);
    }

    pub(super) fn log_graph(
        &mut self,
        path: &str,
        nodes: &[String],
        edges: &[(String, String, String)],
    ) {
        const FRAME_COLOR: [u8; 4] = [220, 220, 220, 255];
        let mut ids: Vec<String> = nodes.to_vec();
        let mut labels: Vec<String> = nodes.to_vec();
        let mut colors: Vec<rerun::Color> = vec![rerun::Color::from(FRAME_COLOR); nodes.len()];
        let mut radii: Vec<f32> = vec![12.0; nodes.len()];
        let mut graph_edges: Vec<(String, String)> = Vec::with_capacity(2 * edges.len());
        let mut seen: std::collections::BTreeMap<String, usize> = Default::default();
        for (from, to, kind) in edges {
            let base = format!("{from} -> {to} ({kind})");
            let count = seen.entry(base.clone()).or_insert(0);
            *count += 1;
            let relation = if *count == 1 {
                base
            } else {
                format!("{base} #{count}")
            };
            ids.push(relation.clone());
            labels.push(kind.clone());
            colors.push(rerun::Color::from(kind_color(kind)));
            radii.push(5.0);
            graph_edges.push((from.clone(), relation.clone()));
            graph_edges.push((relation, to.clone()));
        }
        let graph_nodes = rerun::GraphNodes::new(ids)
            .with_labels(labels)
            .with_colors(colors)
            .with_radii(radii)
            .with_show_labels(true);
        let graph_edges = rerun::GraphEdges::new(graph_edges).with_directed_edges();
        self.log(path.into(), &graph_nodes);
        self.log(path.into(), &graph_edges);
    }

    pub(super) fn log_scalar(&mut self, path: &str, value: f64) {
        if self.is_static {
            self.log(path.into(), &rerun::Scalars::single(value));
            return;
        }
        self.mark_pending();
        let now = self.now_nanos;
        let (nanos, values) = match self.columns.scalars.get_mut(path) {
            Some(column) => column,
            None => self.columns.scalars.entry(path.to_string()).or_default(),
        };
        nanos.push(now);
        values.push(value);
    }

    pub(super) fn log_text(&mut self, path: &str, level: &str, text: &str) {
        let entry = rerun::TextLog::new(text).with_level(level);
        self.log(path.into(), &entry);
    }

    /// Sends everything logged so far and waits for the sink.
    pub(super) fn flush(&mut self) {
        self.send_columns();
        if let Err(err) = self.recording.flush_with_timeout(FLUSH_TIMEOUT) {
            self.keep_error(anyhow::Error::new(err).context("cannot flush the Rerun recording"));
        }
    }

    /// The first error met so far, if any (and forgets it).
    pub(super) fn take_error(&mut self) -> Option<anyhow::Error> {
        self.first_error.take()
    }
}

impl Drop for Stream {
    /// What still waits in [`Columns`] goes out before the recording closes.
    fn drop(&mut self) {
        self.send_columns();
    }
}

/// The viewer layout of `layout`: one large 3D view of `world`, beside it the model graph
/// over the topology log; below, one plot per view of its position errors (one line per
/// frame) and the odometry drift plot; the time panel on the simulation timeline.
pub(super) fn blueprint(layout: &Layout) -> Blueprint {
    let mut plots: Vec<ContainerLike> = layout
        .views
        .iter()
        .map(|view| {
            TimeSeriesView::new(format!("{view}: position errors (m)"))
                .with_origin(super::entity_path(&["errors", view]))
                .into()
        })
        .collect();
    if layout.drift_plot {
        plots.push(
            TimeSeriesView::new("odometry drift (m)")
                .with_origin("drift")
                .into(),
        );
    }
    let top = Horizontal::new([
        Spatial3DView::new("world").with_origin("world").into(),
        Vertical::new([
            GraphView::new("logical model")
                .with_origin("model/graph")
                .into(),
            TextLogView::new("topology changes")
                .with_origin("log/topology")
                .into(),
        ])
        .with_row_shares([3.0, 1.0])
        .into(),
    ])
    .with_column_shares([3.0, 1.2]);
    let root: ContainerLike = if plots.is_empty() {
        top.into()
    } else {
        Vertical::new([top.into(), Horizontal::new(plots).into()])
            .with_row_shares([3.0, 1.2])
            .into()
    };
    Blueprint::new(root).with_auto_views(false).with_time_panel(
        TimePanel::new()
            .with_timeline(SIM_TIMELINE)
            .with_play_state(PlayState::Paused),
    )
}

fn to_f32(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

fn quaternion(q: &UnitQuaternion<f64>) -> rerun::Quaternion {
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

fn split(pose: &Isometry3<f64>) -> ([f32; 3], rerun::Quaternion) {
    let t = pose.translation.vector;
    (to_f32([t.x, t.y, t.z]), quaternion(&pose.rotation))
}

fn placements<'a>(
    poses: impl Iterator<Item = &'a Isometry3<f64>>,
) -> (Vec<[f32; 3]>, Vec<rerun::Quaternion>) {
    poses.map(split).unzip()
}

/// The colour of a relation of `kind` in the model graph.
fn kind_color(kind: &str) -> [u8; 4] {
    match kind.split_whitespace().next().unwrap_or_default() {
        "static" => [120, 140, 170, 255],
        "dynamic" => [240, 150, 40, 255],
        "placement" => [70, 180, 90, 255],
        "observation" => [170, 90, 200, 255],
        "estimate" => [60, 130, 230, 255],
        _ => [150, 150, 150, 255],
    }
}
