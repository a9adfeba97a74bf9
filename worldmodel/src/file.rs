//! Model files: the logical model, observations and systems in TOML (the `[model]` table).
//!
//! ```toml
//! [model]
//! systems = ["youbot"]
//! frames = ["Origin", "Tracking Origin"]
//!
//! [[model.relations]]
//! kind = "static"                   # static | dynamic | placement
//! from = "Origin"
//! to = "Tracking Origin"
//! transform = { translation = [-1.0, -1.0, 0.0], rpy = [0.0, 0.0, 0.0] }
//! # dynamic: motion = "omni_base" | "revolute" | "prismatic", origin = {..}, axis = [0, 0, 1]
//! # placement: dof = "planar" | "full", prior = {..} (optional)
//! # UKF (optional, defaults in RelationNoise::default_for): one std dev per state variable
//! # prior_std = [10.0, 10.0, 1.0]          # planar placement: x, y, yaw
//! # process_noise = [1e-4, 1e-4, 1e-4]     # per √s (random walk in time)
//! # process_noise_per_m = [0.002, 0.002, 0.005] # per √m the odometry on the observation
//! #                                        # paths through it travelled (random walk in
//! #                                        # distance: wheel slip; for map -> odom a slip at
//! #                                        # the robot, in its frame); absent: none
//!
//! [[model.observations]]
//! sensor = "vicon_a"                # one observation per sensor id
//! kind = "pose"                     # pose | position | distance | yaw | orientation | height | state
//! from = "Tracking Origin"
//! to = "Marker"
//! noise = [0.0005, 0.0005, 0.0005, 0.001, 0.001, 0.001]  # std devs, SI units
//! systems = ["youbot"]              # systems that receive the data
//! max_age_secs = 0.5                # optional: older data make estimates unavailable
//! ```
//! Estimators (settings, not logical content): `estimator = "time_aware"` in `[model]` is
//! the default of every system (absent: `"cycle"`); a `[model.estimators]` table overrides it
//! per system (`youbot = "cycle"`); `[model.time_aware]` sets the time-aware estimator's
//! parameters (each optional, defaults of [`crate::TimeAwareConfig`]):
//! ```toml
//! [model]
//! systems = ["youbot", "observer"]
//! frames = ["Origin"]
//! estimator = "time_aware"          # cycle | time_aware
//!
//! [model.estimators]
//! observer = "cycle"
//!
//! [model.time_aware]
//! window_secs = 0.35                # samples kept and queries answered this far back
//! consistency_secs = 0.05           # widest sample gap interpolated across
//! max_future_secs = 1.0             # how far ahead of the newest stamp a sample may be
//! ```
//! Other top-level tables (a scenario's `[sim]`, `[application]`) are ignored. Errors name
//! the file, line and column and the key at fault.

use std::ops::Range;
use std::path::Path;

use nalgebra::{Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;
use toml::Spanned;

use crate::{
    Error, EstimatorKind, Model, MotionModel, ObservationKind, PlacementDof, Pose,
    QUATERNION_NORM_TOLERANCE, RelationKind, Result, TimeAwareConfig,
};

#[derive(Deserialize)]
struct Document {
    model: ModelSpec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelSpec {
    #[serde(default)]
    systems: Vec<Spanned<String>>,
    frames: Vec<Spanned<String>>,
    #[serde(default)]
    relations: Vec<Spanned<RelationSpec>>,
    #[serde(default)]
    observations: Vec<Spanned<ObservationSpec>>,
    estimator: Option<Spanned<String>>,
    #[serde(default)]
    estimators: std::collections::BTreeMap<String, Spanned<String>>,
    time_aware: Option<Spanned<TimeAwareSpec>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TimeAwareSpec {
    window_secs: Option<f64>,
    consistency_secs: Option<f64>,
    max_future_secs: Option<f64>,
}

/// A pose in a model file: translation in metres and either roll-pitch-yaw (radians, applied
/// as yaw·pitch·roll) or a quaternion `[x, y, z, w]`.
#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct PoseSpec {
    #[serde(default)]
    translation: [f64; 3],
    rpy: Option<[f64; 3]>,
    quaternion: Option<[f64; 4]>,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "snake_case")]
enum KindSpec {
    Static,
    Dynamic,
    Placement,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "snake_case")]
enum MotionSpec {
    OmniBase,
    Revolute,
    Prismatic,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RelationSpec {
    kind: KindSpec,
    from: String,
    to: String,
    transform: Option<PoseSpec>,
    motion: Option<MotionSpec>,
    origin: Option<PoseSpec>,
    axis: Option<[f64; 3]>,
    dof: Option<PlacementDof>,
    prior: Option<PoseSpec>,
    // UKF: std devs of the prior and of the random walk of the state variables.
    prior_std: Option<Vec<f64>>,
    process_noise: Option<Vec<f64>>,
    process_noise_per_m: Option<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObservationSpec {
    sensor: String,
    kind: ObservationKind,
    from: String,
    to: String,
    noise: Vec<f64>,
    systems: Vec<String>,
    max_age_secs: Option<f64>,
}

/// Line and column (1-based) of a byte offset in `text`, for error messages about a file.
/// The column counts characters, not bytes; an offset past the end is the end, and one
/// inside a multi-byte character is that character's. Never panics. The one implementation
/// every crate of the workspace uses.
///
/// # Example
/// ```
/// assert_eq!(worldmodel::line_column("a = 1\nb = x", 10), (2, 5));
/// // `§` is two bytes, one character: `x` is the 6th character of its line.
/// assert_eq!(worldmodel::line_column("a = 1\n§ = x", 11), (2, 5));
/// assert_eq!(worldmodel::line_column("§", 1), (1, 1)); // inside `§`
/// ```
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..text.floor_char_boundary(offset)).unwrap_or("");
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |nl| nl + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    (line, column)
}

/// Where a TOML document writes a key: the line and column (1-based, see [`line_column`])
/// of the value at `path`, a dotted key with array indices
/// (`sim.robots[1].odometry.timing.rate_hz`), or, when the document lacks it (a missing
/// key, a default), of the deepest table or array along the path that it has. `None` when
/// the text is not TOML or lacks even the first key.
///
/// # Example
/// ```
/// let text = "[sim]\ndt_secs = 0.01\n[[sim.robots]]\nname = \"a\"\n[[sim.robots]]\nname = \"b\"\n";
/// assert_eq!(worldmodel::key_line_column(text, "sim.dt_secs"), Some((2, 11)));
/// assert_eq!(worldmodel::key_line_column(text, "sim.robots[1].name"), Some((6, 8)));
/// assert_eq!(worldmodel::key_line_column(text, "application.x"), None);
/// ```
pub fn key_line_column(text: &str, path: &str) -> Option<(usize, usize)> {
    key_span(text, path).map(|span| line_column(text, span.start))
}

/// The value of `key` in `table`.
fn in_table<'t, 'i>(
    table: &'t toml::de::DeTable<'i>,
    key: &str,
) -> Option<&'t Spanned<toml::de::DeValue<'i>>> {
    table
        .iter()
        .find(|(k, _)| k.get_ref().as_ref() == key)
        .map(|(_, v)| v)
}

/// The span of [`key_line_column`].
fn key_span(text: &str, path: &str) -> Option<Range<usize>> {
    use toml::de::DeValue;
    let root = toml::de::DeTable::parse(text).ok()?;
    let mut found: Option<&Spanned<DeValue<'_>>> = None;
    for segment in path.split('.') {
        let (key, indices) = segment.split_once('[').unwrap_or((segment, ""));
        let next = match found.map(Spanned::get_ref) {
            None => in_table(root.get_ref(), key),
            Some(DeValue::Table(t)) => in_table(t, key),
            Some(_) => None,
        };
        let Some(mut value) = next else { break };
        found = Some(value);
        for index in indices.split('[') {
            let Ok(i) = index.trim_end_matches(']').parse::<usize>() else {
                break;
            };
            let DeValue::Array(a) = value.get_ref() else {
                break;
            };
            let Some(element) = a.get(i) else { break };
            value = element;
            found = Some(value);
        }
    }
    found.map(Spanned::span)
}

fn at(text: &str, file: &str, span: Range<usize>, message: String) -> Error {
    let (line, column) = line_column(text, span.start);
    Error::ModelFile {
        file: file.to_string(),
        line,
        column,
        message,
    }
}

fn pose_of(spec: &PoseSpec, key: &str) -> std::result::Result<Pose, String> {
    let rotation = match (spec.rpy, spec.quaternion) {
        (Some(_), Some(_)) => return Err(format!("`{key}`: give either `rpy` or `quaternion`")),
        (Some([r, p, y]), None) => UnitQuaternion::from_euler_angles(r, p, y),
        (None, Some(q)) => {
            let raw = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
            if (raw.norm() - 1.0).abs() > QUATERNION_NORM_TOLERANCE || !raw.norm().is_finite() {
                return Err(format!(
                    "`{key}.quaternion` is not normalized (|q| = {}, tolerance {QUATERNION_NORM_TOLERANCE})",
                    raw.norm()
                ));
            }
            UnitQuaternion::new_normalize(raw)
        }
        (None, None) => UnitQuaternion::identity(),
    };
    let t = spec.translation;
    if t.iter().any(|v| !v.is_finite())
        || spec.rpy.is_some_and(|r| r.iter().any(|v| !v.is_finite()))
    {
        return Err(format!("`{key}` has a non-finite value"));
    }
    Ok(Pose::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        rotation,
    ))
}

fn relation_kind(spec: &RelationSpec) -> std::result::Result<RelationKind, String> {
    let need = |v: Option<PoseSpec>, key: &str| v.ok_or_else(|| format!("missing key `{key}`"));
    Ok(match spec.kind {
        KindSpec::Static => RelationKind::Static {
            transform: pose_of(&need(spec.transform, "transform")?, "transform")?,
        },
        KindSpec::Placement => RelationKind::Placement {
            dof: spec.dof.unwrap_or(PlacementDof::Full),
            prior: spec.prior.map(|p| pose_of(&p, "prior")).transpose()?,
        },
        KindSpec::Dynamic => {
            let motion = spec.motion.ok_or("missing key `motion`")?;
            let joint = || -> std::result::Result<(Pose, Unit<Vector3<f64>>), String> {
                let origin = spec
                    .origin
                    .map(|o| pose_of(&o, "origin"))
                    .transpose()?
                    .unwrap_or_else(Pose::identity);
                let [x, y, z] = spec.axis.ok_or("missing key `axis`")?;
                let axis = Vector3::new(x, y, z);
                if axis.norm().is_nan() || axis.norm() <= 1e-9 || !axis.norm().is_finite() {
                    return Err("`axis` must be a finite non-zero vector".to_string());
                }
                Ok((origin, Unit::new_normalize(axis)))
            };
            RelationKind::Dynamic {
                motion: match motion {
                    MotionSpec::OmniBase => MotionModel::OmniBase,
                    MotionSpec::Revolute => {
                        let (origin, axis) = joint()?;
                        MotionModel::Revolute { origin, axis }
                    }
                    MotionSpec::Prismatic => {
                        let (origin, axis) = joint()?;
                        MotionModel::Prismatic { origin, axis }
                    }
                },
            }
        }
    })
}

/// The UKF noise of a relation: the keys given, the defaults for the others.
fn relation_noise(spec: &RelationSpec, kind: &RelationKind) -> Option<crate::RelationNoise> {
    if spec.prior_std.is_none()
        && spec.process_noise.is_none()
        && spec.process_noise_per_m.is_none()
    {
        return None;
    }
    let defaults = crate::RelationNoise::default_for(kind);
    Some(crate::RelationNoise {
        prior_std: spec.prior_std.clone().unwrap_or(defaults.prior_std),
        process_noise: spec.process_noise.clone().unwrap_or(defaults.process_noise),
        process_noise_per_m: spec
            .process_noise_per_m
            .clone()
            .unwrap_or(defaults.process_noise_per_m),
    })
}

/// Parses the `[model]` table of a TOML document into a [`Model`]. `file` names the file in
/// errors ([`Error::ModelFile`] with line and column).
///
/// # Example
/// ```
/// let text = r#"
/// [model]
/// frames = ["Origin", "Baton"]
/// [[model.relations]]
/// kind = "placement"
/// from = "Origin"
/// to = "Nowhere"
/// "#;
/// let err = worldmodel::parse_model(text, "world.toml").unwrap_err();
/// assert_eq!(err.to_string(), "world.toml:4:1: relation `Origin` -> `Nowhere`: unknown frame `Nowhere`");
/// ```
pub fn parse_model(text: &str, file: &str) -> Result<Model> {
    let document: Document = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        at(text, file, span, e.message().trim().to_string())
    })?;
    let spec = document.model;
    let mut model = Model::new();
    for system in &spec.systems {
        model
            .add_system(system.get_ref())
            .map_err(|e| at(text, file, system.span(), format!("systems: {e}")))?;
    }
    if let Some(kind) = &spec.estimator {
        let parsed = kind
            .get_ref()
            .parse::<EstimatorKind>()
            .map_err(|e| at(text, file, kind.span(), format!("estimator: {e}")))?;
        model.set_default_estimator(parsed);
    }
    for (system, kind) in &spec.estimators {
        let parsed = kind
            .get_ref()
            .parse::<EstimatorKind>()
            .map_err(|e| at(text, file, kind.span(), format!("estimators.{system}: {e}")))?;
        model
            .set_system_estimator(system, parsed)
            .map_err(|e| at(text, file, kind.span(), format!("estimators: {e}")))?;
    }
    if let Some(ta) = &spec.time_aware {
        let t = ta.get_ref();
        let defaults = TimeAwareConfig::default();
        let config = TimeAwareConfig {
            window_secs: t.window_secs.unwrap_or(defaults.window_secs),
            consistency_secs: t.consistency_secs.unwrap_or(defaults.consistency_secs),
            max_future_secs: t.max_future_secs.unwrap_or(defaults.max_future_secs),
        };
        model
            .set_time_aware_config(config)
            .map_err(|e| at(text, file, ta.span(), format!("time_aware: {e}")))?;
    }
    for frame in &spec.frames {
        model
            .add_frame(frame.get_ref())
            .map_err(|e| at(text, file, frame.span(), format!("frames: {e}")))?;
    }
    for relation in &spec.relations {
        let span = relation.span();
        let r = relation.get_ref();
        let name = format!("relation `{}` -> `{}`", r.from, r.to);
        let kind =
            relation_kind(r).map_err(|m| at(text, file, span.clone(), format!("{name}: {m}")))?;
        let noise = relation_noise(r, &kind);
        model
            .add_relation_with_noise(&r.from, &r.to, kind, noise)
            .map_err(|e| at(text, file, span.clone(), format!("{name}: {e}")))?;
    }
    for observation in &spec.observations {
        let span = observation.span();
        let o = observation.get_ref();
        let observation = model.frame(&o.from).and_then(|from| {
            Ok(crate::Observation {
                sensor: o.sensor.clone(),
                from,
                to: model.frame(&o.to)?,
                kind: o.kind,
                noise_std: o.noise.clone(),
                systems: o.systems.clone(),
                max_age_secs: o.max_age_secs,
            })
        });
        observation
            .and_then(|ob| model.add_observation(ob))
            .map_err(|e| {
                at(
                    text,
                    file,
                    span.clone(),
                    format!("observation `{}`: {e}", o.sensor),
                )
            })?;
    }
    Ok(model)
}

/// Reads and parses a model file; see [`parse_model`].
pub fn load_model_file(path: &Path) -> Result<Model> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::ModelFile {
        file: file.clone(),
        line: 0,
        column: 0,
        message: e.to_string(),
    })?;
    parse_model(&text, &file)
}
