//! The one error type of the crate.

/// Everything that can go wrong in `sim`: a bad scenario file, a bad parameter, a bad command.
///
/// Each variant names its culprit: the file, line and column of a TOML error, the dotted
/// path of a parameter (`sim.robots[0].odometry.rate_hz`), the frame, sensor or robot.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The scenario file could not be read.
    #[error("cannot read {file}: {source}")]
    Io {
        /// Path of the file.
        file: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The scenario file is not valid TOML or does not match the `[sim]` schema.
    #[error("{file}:{line}:{column}: key `{key}`: {message}")]
    Toml {
        /// Name of the file (as given to [`crate::SimConfig::from_toml_str`]).
        file: String,
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column of the offending text.
        column: usize,
        /// The key at fault (the key on that line, or the missing/unknown field).
        key: String,
        /// What the TOML parser said.
        message: String,
    },
    /// A parameter has a value outside its domain (negative rate or noise, empty list, ...).
    #[error("invalid parameter `{parameter}`: {reason}")]
    InvalidParameter {
        /// Dotted path of the parameter, e.g. `sim.vicon.position_noise_m`.
        parameter: String,
        /// Why the value is refused.
        reason: String,
    },
    /// A parameter refers to a frame that the configuration does not name.
    #[error("parameter `{parameter}` refers to unknown frame `{frame}`")]
    UnknownFrame {
        /// Dotted path of the parameter.
        parameter: String,
        /// The frame name that is not defined.
        frame: String,
    },
    /// A parameter refers to a system (robot) that the configuration does not define.
    #[error("parameter `{parameter}` refers to unknown system `{system}`")]
    UnknownSystem {
        /// Dotted path of the parameter.
        parameter: String,
        /// The system id that is not defined.
        system: String,
    },
    /// Two frames carry the same name.
    #[error("frame `{frame}` is named twice (second time by `{parameter}`)")]
    DuplicateFrame {
        /// Dotted path of the second definition.
        parameter: String,
        /// The repeated name.
        frame: String,
    },
    /// Two sensors (or two systems) carry the same id.
    #[error("id `{id}` is used twice (second time by `{parameter}`)")]
    DuplicateId {
        /// Dotted path of the second use.
        parameter: String,
        /// The repeated id.
        id: String,
    },
    /// The baton does not fit between the open fingers.
    #[error(
        "parameter `{parameter}`: baton diameter {diameter_m} m does not fit the gripper opening {opening_m} m"
    )]
    BatonWiderThanGripper {
        /// Dotted path of the baton diameter.
        parameter: String,
        /// Baton diameter, metres.
        diameter_m: f64,
        /// Largest gripper opening (two strokes), metres.
        opening_m: f64,
    },
    /// A refused parameter and where the scenario file writes it (the value, or the table
    /// that lacks it); see [`crate::SimConfig::validate_in`].
    #[error("{file}:{line}:{column}: {error}")]
    InFile {
        /// Name of the file.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column, in characters.
        column: usize,
        /// The refusal, naming the parameter.
        error: Box<Error>,
    },
    /// A robot index that the world does not have.
    #[error("no robot with index {robot} (the world has {count})")]
    UnknownRobot {
        /// The index asked for.
        robot: usize,
        /// How many robots there are.
        count: usize,
    },
    /// A command with a NaN or infinite value.
    #[error("command `{command}` has a non-finite value")]
    NonFiniteCommand {
        /// Name of the command (`set_base_twist`, ...).
        command: String,
    },
}

/// Result with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// The dotted path of the parameter at fault (`sim.robots[0].odometry.timing.rate_hz`),
    /// for the errors that name one.
    pub fn parameter(&self) -> Option<&str> {
        match self {
            Error::InvalidParameter { parameter, .. }
            | Error::UnknownFrame { parameter, .. }
            | Error::UnknownSystem { parameter, .. }
            | Error::DuplicateFrame { parameter, .. }
            | Error::DuplicateId { parameter, .. }
            | Error::BatonWiderThanGripper { parameter, .. } => Some(parameter),
            Error::InFile { error, .. } => error.parameter(),
            Error::Io { .. }
            | Error::Toml { .. }
            | Error::UnknownRobot { .. }
            | Error::NonFiniteCommand { .. } => None,
        }
    }

    /// This error located in `text` (the scenario document) when it names a parameter that
    /// the document writes, or that lies in a table it has ([`Error::InFile`]); else as it is.
    pub fn located_in(self, text: &str, file: &str) -> Self {
        let position = self
            .parameter()
            .and_then(|p| worldmodel::key_line_column(text, p));
        match position {
            Some((line, column)) if !matches!(self, Error::InFile { .. }) => Error::InFile {
                file: file.to_string(),
                line,
                column,
                error: Box::new(self),
            },
            _ => self,
        }
    }

    /// Shorthand for [`Error::InvalidParameter`].
    pub(crate) fn invalid(parameter: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidParameter {
            parameter: parameter.into(),
            reason: reason.into(),
        }
    }
}
