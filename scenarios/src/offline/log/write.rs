//! Writing a sensor log as an application runs (`--record-log`): numbers in their shortest
//! round-trip form, so a written log reads back bit for bit.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use worldmodel::{Measurement, Model, PlacementDof, Pose, RelationKind, Sample};

use super::{LOG_HEADER, SCENARIO_COMMENT};

/// Appends `v` as a CSV field (shortest round-trip form: a written log reads back bit for bit).
fn push_number(line: &mut String, v: f64) {
    use std::fmt::Write as _;
    let _ = write!(line, ",{v}");
}

fn push_pose(line: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.coords; // [x, y, z, w]
    for v in [t.x, t.y, t.z, q[0], q[1], q[2], q[3]] {
        push_number(line, v);
    }
}

/// The values of a measurement in log order.
fn push_measurement(line: &mut String, value: &Measurement) {
    match value {
        Measurement::Pose(p) => push_pose(line, p),
        Measurement::Position(v) => v.iter().for_each(|x| push_number(line, *x)),
        Measurement::Orientation(q) => q.coords.iter().for_each(|x| push_number(line, *x)),
        Measurement::Distance(d) | Measurement::Yaw(d) | Measurement::Height(d) => {
            push_number(line, *d)
        }
        Measurement::State(q) => q.iter().for_each(|x| push_number(line, *x)),
    }
}

/// Writes a sensor log as an application runs (`--record-log PATH`); a disabled writer
/// does nothing.
#[derive(Debug, Default)]
pub struct LogWriter {
    out: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    line: String,
}

impl LogWriter {
    /// A writer that writes nothing.
    pub fn disabled() -> Self {
        Self::default()
    }

    /// A writer to `path` (created or truncated), with the header comment written.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        use anyhow::Context as _;
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create the log {}", path.display()))?;
        let mut writer = Self {
            out: Some((path.to_path_buf(), std::io::BufWriter::new(file))),
            line: String::new(),
        };
        writer.raw(LOG_HEADER)?;
        Ok(writer)
    }

    /// A writer to `path` if given, else a disabled one.
    pub fn maybe_create(path: Option<&Path>) -> anyhow::Result<Self> {
        path.map_or_else(|| Ok(Self::disabled()), Self::create)
    }

    /// Names the scenario file the log is recorded with (a [`SCENARIO_COMMENT`] line; the
    /// path made absolute when it can be).
    pub fn scenario(&mut self, path: &Path) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        self.raw(&format!("{SCENARIO_COMMENT}{}", path.display()))
    }

    /// Whether it writes.
    pub fn is_enabled(&self) -> bool {
        self.out.is_some()
    }

    fn raw(&mut self, text: &str) -> anyhow::Result<()> {
        use anyhow::Context as _;
        if let Some((path, out)) = &mut self.out {
            writeln!(out, "{text}").with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }

    fn emit(&mut self) -> anyhow::Result<()> {
        let line = std::mem::take(&mut self.line);
        let result = self.raw(&line);
        self.line = line;
        result
    }

    fn start(&mut self, t_secs: f64, record: &str) {
        self.line.clear();
        self.line.push_str(&format!("{t_secs},{record}"));
    }

    /// A sample `system` received at `t_secs` (`batch`: pushed with the other batch rows of
    /// this time and system in one call).
    pub fn sample(
        &mut self,
        t_secs: f64,
        system: &str,
        sample: &Sample,
        batch: bool,
    ) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, if batch { "batch" } else { "sample" });
        self.line.push_str(&format!(",{system},{}", sample.sensor));
        push_number(&mut self.line, sample.stamp_secs);
        push_measurement(&mut self.line, &sample.value);
        if let Some(c) = &sample.covariance {
            for i in 0..c.nrows() {
                for j in 0..c.ncols() {
                    push_number(&mut self.line, c[(i, j)]);
                }
            }
        }
        self.emit()
    }

    /// The true `from_from_to` at `t_secs`.
    pub fn truth(&mut self, t_secs: f64, from: &str, to: &str, pose: &Pose) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "truth");
        self.line.push_str(&format!(",{from},{to}"));
        push_pose(&mut self.line, pose);
        self.emit()
    }

    /// The relation `from → to` was removed at `t_secs`.
    pub fn remove(&mut self, t_secs: f64, from: &str, to: &str) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "remove");
        self.line.push_str(&format!(",{from},{to}"));
        self.emit()
    }

    /// The relation `from → to` of `kind` was added at `t_secs` (a Dynamic Connection
    /// cannot be written: an error).
    pub fn add(
        &mut self,
        t_secs: f64,
        from: &str,
        to: &str,
        kind: &RelationKind,
    ) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "add");
        self.line.push_str(&format!(",{from},{to}"));
        match kind {
            RelationKind::Static { transform } => {
                self.line.push_str(",static");
                push_pose(&mut self.line, transform);
            }
            RelationKind::Placement { dof, prior } => {
                self.line.push_str(match dof {
                    PlacementDof::Planar => ",placement,planar",
                    PlacementDof::Full => ",placement,full",
                });
                if let Some(p) = prior {
                    push_pose(&mut self.line, p);
                }
            }
            RelationKind::Dynamic { .. } => {
                anyhow::bail!("the sensor log cannot carry the Dynamic Connection {from} -> {to}")
            }
        }
        self.emit()
    }

    /// Flushes the file.
    pub fn finish(&mut self) -> anyhow::Result<()> {
        use anyhow::Context as _;
        if let Some((path, out)) = &mut self.out {
            out.flush()
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

/// The logical relations of a model, for finding the topology changes an application made
/// (see [`LogWriter::changes`]).
pub(crate) type RelationSnapshot = Vec<(worldmodel::RelationId, String, String, RelationKind)>;

/// The relations of `model` now.
pub(crate) fn snapshot(model: &Model) -> RelationSnapshot {
    model
        .relations()
        .map(|(id, r)| {
            (
                id,
                model.frame_name(r.from).to_string(),
                model.frame_name(r.to).to_string(),
                r.kind.clone(),
            )
        })
        .collect()
}

impl LogWriter {
    /// Writes the topology changes between two snapshots at `t_secs`: removals first, then
    /// additions (the order of a grasp, which replaces one placement by another).
    pub(crate) fn changes(
        &mut self,
        t_secs: f64,
        before: &RelationSnapshot,
        after: &RelationSnapshot,
    ) -> anyhow::Result<()> {
        for (id, from, to, _) in before {
            if !after.iter().any(|(a, ..)| a == id) {
                self.remove(t_secs, from, to)?;
            }
        }
        for (id, from, to, kind) in after {
            if !before.iter().any(|(b, ..)| b == id) {
                self.add(t_secs, from, to, kind)?;
            }
        }
        Ok(())
    }
}
