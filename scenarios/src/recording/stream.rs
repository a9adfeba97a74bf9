//! The Rerun side of [`super::Recorder`]: builds chunks with ids from counters and sends
//! them to a file or a viewer.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use anyhow::Context as _;
use nalgebra::Isometry3;
use rerun::blueprint::components::PlayState;
use rerun::blueprint::{
    Blueprint, GraphView, Horizontal, Spatial3DView, TextLogView, TimePanel, TimeSeriesView,
    Vertical,
};
use rerun::external::re_log_types::{LogMsg, SetStoreInfo};
use rerun::external::re_tuid::Tuid;
use rerun::log::{Chunk, ChunkId, RowId};
use rerun::sink::{FileSink, FileSinkOptions, LogSink, SinkFlushError};
use rerun::{
    AsComponents, EntityPath, RecordingStream, RecordingStreamBuilder, SerializedComponentBatch,
    TimeCell, TimePoint,
};

use super::{APPLICATION_ID, SIM_TIMELINE};

/// The clock part of every row and chunk id: 2026-01-01T00:00:00Z in nanoseconds. Ids are
/// this plus a counter, so they keep the logging order and do not depend on the wall clock.
const ID_EPOCH_NANOS: u64 = 1_767_225_600_000_000_000;

/// A pending chunk is sent once it holds this many rows ...
const MAX_ROWS_PER_CHUNK: usize = 256;
/// ... or about this many bytes of point data.
const MAX_BYTES_PER_CHUNK: usize = 1 << 20;

/// How long a flush waits for the file or the viewer.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(30);

/// Rows of one entity waiting to become a chunk.
struct Pending {
    chunk_id: ChunkId,
    rows: Vec<(RowId, TimePoint, Vec<SerializedComponentBatch>)>,
    bytes: usize,
}

/// An open Rerun recording with deterministic ids and the current simulation time.
pub(super) struct Stream {
    recording: RecordingStream,
    time: TimePoint,
    next_row: u64,
    next_chunk: u64,
    pending: BTreeMap<String, Pending>,
    first_error: Option<anyhow::Error>,
}

/// A [`FileSink`] that gives the store-info message a fixed id, the one id the SDK otherwise
/// takes from the clock.
struct ReproducibleFileSink(FileSink);

impl LogSink for ReproducibleFileSink {
    fn send(&self, msg: LogMsg) {
        let msg = match msg {
            LogMsg::SetStoreInfo(info) => LogMsg::SetStoreInfo(SetStoreInfo {
                row_id: Tuid::from_nanos_and_inc(ID_EPOCH_NANOS, 0),
                ..info
            }),
            other => other,
        };
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        LogSink::flush_blocking(&self.0, timeout)
    }

    fn defers_finalization_to_shutdown(&self) -> bool {
        true
    }
}

impl Stream {
    pub(super) fn to_file(path: &Path, recording_id: &str) -> anyhow::Result<Self> {
        // No footer: its chunk manifest stores arrow field metadata from `HashMap`s with a
        // per-process random order, the only part of the file that would differ between two
        // recordings of the same run. A footer can be added later: `rerun rrd optimize`.
        let sink = FileSink::with_options(path, FileSinkOptions { write_footer: true })
            .with_context(|| format!("cannot create the recording {}", path.display()))?;
        let (_enabled, store_info, _properties, batcher_config, batcher_hooks, _blueprint) =
            RecordingStreamBuilder::new(APPLICATION_ID)
                .recording_id(recording_id)
                .into_args();
        let recording = RecordingStream::new(
            store_info,
            None,
            batcher_config,
            batcher_hooks,
            Box::new(ReproducibleFileSink(sink)),
        )
        .context("cannot start the Rerun recording")?;
        Ok(Self::new(recording, recording_id))
    }

    pub(super) fn spawn(recording_id: &str) -> anyhow::Result<Self> {
        let recording = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_id(recording_id)
            .enabled(true)
            .with_default_blueprint(default_blueprint())
            .spawn()
            .context("cannot spawn the Rerun viewer (is `rerun` on PATH? pip install 'rerun-sdk==0.36.3')")?;
        Ok(Self::new(recording, recording_id))
    }

    fn new(recording: RecordingStream, recording_id: &str) -> Self {
        recording.set_log_time_enabled(false);
        recording.set_log_tick_enabled(false);
        let mut stream = Self {
            recording,
            time: TimePoint::default(),
            next_row: 1,
            next_chunk: 1,
            pending: BTreeMap::new(),
            first_error: None,
        };
        stream.set_time_secs(0.0);
        stream.log_static(
            EntityPath::properties(),
            &rerun::RecordingInfo::new().with_name(recording_id),
        );
        stream.log_static("world".into(), &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
        stream
    }

    fn row_id(&mut self) -> RowId {
        let id = RowId::from_tuid(Tuid::from_nanos_and_inc(ID_EPOCH_NANOS, self.next_row));
        self.next_row += 1;
        id
    }

    fn chunk_id(&mut self) -> ChunkId {
        let id = ChunkId::from_tuid(Tuid::from_nanos_and_inc(ID_EPOCH_NANOS, self.next_chunk));
        self.next_chunk += 1;
        id
    }

    fn keep_error(&mut self, error: anyhow::Error) {
        if self.first_error.is_none() {
            self.first_error = Some(error);
        }
    }

    pub(super) fn set_time_secs(&mut self, t_secs: f64) {
        let nanos = (t_secs * 1e9).round();
        // Clamped: i64::MIN is not a valid time.
        let nanos = nanos.clamp(-9.2e18, 9.2e18) as i64;
        self.time = TimePoint::default();
        self.time
            .insert_cell(SIM_TIMELINE, TimeCell::from_duration_nanos(nanos));
    }

    /// Sends a static (timeless) row at once, in a chunk of its own.
    fn log_static(&mut self, path: EntityPath, archetype: &dyn AsComponents) {
        let row_id = self.row_id();
        let chunk_id = self.chunk_id();
        match Chunk::builder_with_id(chunk_id, path)
            .with_archetype(row_id, TimePoint::default(), archetype)
            .build()
        {
            Ok(chunk) => self.recording.send_chunk(chunk),
            Err(err) => {
                self.keep_error(anyhow::Error::new(err).context("cannot build a static chunk"))
            }
        }
    }

    /// Adds a row at the current time to the pending chunk of `path`, sending the chunk when
    /// it is full.
    fn log_row(&mut self, path: &str, archetype: &dyn AsComponents, bytes: usize) {
        let row_id = self.row_id();
        let mut pending = match self.pending.remove(path) {
            Some(pending) => pending,
            None => Pending {
                chunk_id: self.chunk_id(),
                rows: Vec::new(),
                bytes: 0,
            },
        };
        pending
            .rows
            .push((row_id, self.time.clone(), archetype.as_serialized_batches()));
        pending.bytes += bytes;
        if pending.rows.len() >= MAX_ROWS_PER_CHUNK || pending.bytes >= MAX_BYTES_PER_CHUNK {
            self.send(path, pending);
        } else {
            self.pending.insert(path.to_owned(), pending);
        }
    }

    fn send(&mut self, path: &str, pending: Pending) {
        let builder = pending.rows.into_iter().fold(
            Chunk::builder_with_id(pending.chunk_id, EntityPath::from(path)),
            |builder, (row_id, time, batches)| {
                builder.with_serialized_batches(row_id, time, batches)
            },
        );
        match builder.build() {
            Ok(chunk) => self.recording.send_chunk(chunk),
            Err(err) => self.keep_error(anyhow::Error::new(err).context("cannot build a chunk")),
        }
    }

    pub(super) fn log_pose(&mut self, path: &str, world_from_frame: &Isometry3<f64>) {
        let t = world_from_frame.translation.vector;
        let q = world_from_frame.rotation;
        let transform = rerun::Transform3D::from_translation([t.x as f32, t.y as f32, t.z as f32])
            .with_quaternion(rerun::Quaternion::from_xyzw([
                q.i as f32, q.j as f32, q.k as f32, q.w as f32,
            ]));
        self.log_row(path, &transform, 0);
    }

    pub(super) fn log_box(&mut self, path: &str, half_extents_m: [f64; 3], color: [u8; 4]) {
        let boxes = rerun::Boxes3D::from_half_sizes([to_f32(half_extents_m)])
            .with_colors([rerun::Color::from(color)]);
        self.log_row(path, &boxes, 0);
    }

    pub(super) fn log_cylinder(
        &mut self,
        path: &str,
        radius_m: f64,
        length_m: f64,
        color: [u8; 4],
    ) {
        let cylinders =
            rerun::Cylinders3D::from_lengths_and_radii([length_m as f32], [radius_m as f32])
                .with_colors([rerun::Color::from(color)]);
        self.log_row(path, &cylinders, 0);
    }

    pub(super) fn log_points(
        &mut self,
        path: &str,
        points: &[[f64; 3]],
        color: [u8; 4],
        radius_m: f64,
    ) {
        let positions: Vec<[f32; 3]> = points.iter().copied().map(to_f32).collect();
        let bytes = 12 * positions.len();
        let points = rerun::Points3D::new(positions)
            .with_colors([rerun::Color::from(color)])
            .with_radii([radius_m as f32]);
        self.log_row(path, &points, bytes);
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
        self.log_row(path, &arrows, 24 * count);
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
        let mut seen: BTreeMap<String, usize> = BTreeMap::new();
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
        let bytes = ids.iter().map(String::len).sum::<usize>() * 2;
        let graph_nodes = rerun::GraphNodes::new(ids)
            .with_labels(labels)
            .with_colors(colors)
            .with_radii(radii)
            .with_show_labels(true);
        let graph_edges = rerun::GraphEdges::new(graph_edges).with_directed_edges();
        self.log_row(path, &graph_nodes, bytes);
        self.log_row(path, &graph_edges, bytes);
    }

    pub(super) fn log_scalar(&mut self, path: &str, value: f64) {
        self.log_row(path, &rerun::Scalars::single(value), 0);
    }

    pub(super) fn log_text(&mut self, path: &str, level: &str, text: &str) {
        let entry = rerun::TextLog::new(text).with_level(level);
        self.log_row(path, &entry, text.len());
    }

    /// Sends every pending chunk and waits for the sink.
    pub(super) fn flush(&mut self) {
        self.send_pending();
        if let Err(err) = self.recording.flush_with_timeout(FLUSH_TIMEOUT) {
            self.keep_error(anyhow::Error::new(err).context("cannot flush the Rerun recording"));
        }
    }

    /// The first error met so far, if any (and forgets it).
    pub(super) fn take_error(&mut self) -> Option<anyhow::Error> {
        self.first_error.take()
    }

    fn send_pending(&mut self) {
        let pending = std::mem::take(&mut self.pending);
        for (path, pending) in pending {
            self.send(&path, pending);
        }
    }
}

impl Drop for Stream {
    /// Sends what is pending; the recording stream then closes the file or connection.
    fn drop(&mut self) {
        self.send_pending();
    }
}

/// The viewer layout sent with `--spawn`: the 3D world beside the model graph, all position
/// errors in one plot and the topology log, following the latest time. Not written to files:
/// the blueprint's ids are random, which would make recordings of the same run differ.
fn default_blueprint() -> Blueprint {
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("world").with_origin("world").into(),
            Vertical::new([
                GraphView::new("logical model")
                    .with_origin("model/graph")
                    .into(),
                TimeSeriesView::new("position errors (m)")
                    .with_origin("errors")
                    .into(),
                TextLogView::new("topology changes")
                    .with_origin("log/topology")
                    .into(),
            ])
            .with_row_shares([2.0, 2.0, 1.0])
            .into(),
        ])
        .with_column_shares([3.0, 2.0]),
    )
    .with_time_panel(
        TimePanel::new()
            .with_timeline(SIM_TIMELINE)
            .with_play_state(PlayState::Following),
    )
}

fn to_f32(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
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
