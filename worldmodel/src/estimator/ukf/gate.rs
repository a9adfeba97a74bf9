//! The outlier gate of the UKF view: per sensor, whether a sample whose innovation is
//! improbable under its filter's prediction (normalised innovation squared above
//! [`super::unscented::outlier_bound`], the χ² quantile of probability 1 − 10⁻⁶) is
//! refused. A single wrong detection (a laser pole detector taking an arm link for the
//! baton, 0.2–0.4 m off) otherwise pulls every relation of its filter: in the handover it
//! threw the other robot 0.66 m off in the receiver's view (issue 19).

/// After this many samples of one sensor in a row refused as outliers by a filter, its
/// gate opens: the next ones are taken whatever their innovation: the filter, not the
/// sensor, is then wrong (a prior far off with too small a spread, a robot moved by hand).
pub(crate) const MAX_REFUSED_IN_A_ROW: u8 = 3;

/// A sensor's gate arms once this many of its samples in a row were probable under the
/// filter's prediction: the filter has shown it predicts that sensor (a first update across
/// a wide prior can leave a filter far more confident than right, issue 19: refusing what
/// follows would freeze the error in).
pub(crate) const PROBABLE_TO_ARM: u8 = 3;

/// What a filter did with one sample of a sensor, for the sensor's gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// Taken, its innovation within the outlier bound.
    Probable,
    /// Taken although above the bound (its gate was open).
    Improbable,
    /// Refused as an outlier.
    Refused,
}

/// One sensor's outlier gate: armed by [`PROBABLE_TO_ARM`] probable samples in a row,
/// opened again by [`MAX_REFUSED_IN_A_ROW`] refusals in a row.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct SensorGate {
    probable_in_a_row: u8,
    refused_in_a_row: u8,
    /// Whether its samples are refused when improbable.
    pub armed: bool,
}

impl SensorGate {
    /// The gate after a verdict on one of its sensor's samples.
    pub(crate) fn next(self, verdict: Verdict) -> Self {
        match verdict {
            Verdict::Probable => {
                let probable_in_a_row = (self.probable_in_a_row + 1).min(PROBABLE_TO_ARM);
                Self {
                    probable_in_a_row,
                    refused_in_a_row: 0,
                    armed: self.armed || probable_in_a_row >= PROBABLE_TO_ARM,
                }
            }
            Verdict::Improbable => Self {
                probable_in_a_row: 0,
                ..self
            },
            Verdict::Refused if self.refused_in_a_row + 1 >= MAX_REFUSED_IN_A_ROW => {
                Self::default()
            }
            Verdict::Refused => Self {
                refused_in_a_row: self.refused_in_a_row + 1,
                ..self
            },
        }
    }

    /// Whether a probable sample leaves it as it is.
    pub(crate) fn steady(self) -> bool {
        self.armed && self.refused_in_a_row == 0 && self.probable_in_a_row >= PROBABLE_TO_ARM
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gate_arms_after_three_probable_and_opens_after_three_refused() {
        let after = |verdicts: &[Verdict]| {
            verdicts
                .iter()
                .fold(SensorGate::default(), |g, v| g.next(*v))
        };
        use Verdict::{Improbable as I, Probable as P, Refused as R};
        assert!(!after(&[P, P]).armed);
        assert!(after(&[P, P, P]).armed);
        // An improbable sample taken breaks the run of probable ones.
        assert!(!after(&[P, P, I, P, P]).armed);
        assert!(after(&[P, P, I, P, P, P]).armed);
        // Armed, two refusals keep it armed; a probable one ends the run of refusals.
        assert!(after(&[P, P, P, R, R]).armed);
        assert!(after(&[P, P, P, R, R, P, R, R]).armed);
        // The third refusal in a row opens it, until three probable again.
        assert!(!after(&[P, P, P, R, R, R]).armed);
        assert!(!after(&[P, P, P, R, R, R, P, P]).armed);
        assert!(after(&[P, P, P, R, R, R, P, P, P]).armed);
        assert!(after(&[P, P, P]).steady());
        assert!(!after(&[P, P, P, R]).steady());
    }
}
