//! A small Levenberg–Marquardt solver on nalgebra's Cholesky (no released LM crate uses
//! nalgebra 0.35), with the numeric Jacobian, the observability check and the covariance the
//! calibration reports.
//!
//! Each step solves `(JᵀJ + λ·D) δ = −Jᵀr` with `D` the diagonal of `JᵀJ` (Marquardt's
//! scaling; floored so that a flat direction stays solvable), accepts it when the cost
//! `½|r|²` falls (then `λ /= 3`) and otherwise raises `λ` fourfold.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

/// The numeric Jacobian `∂r/∂x` of the free parameters by central differences (columns of
/// fixed parameters are zero). Step `1e-6 · max(1, |xᵢ|)`.
pub fn jacobian(
    f: &impl Fn(&DVector<f64>) -> DVector<f64>,
    x: &DVector<f64>,
    free: &[bool],
) -> DMatrix<f64> {
    let rows = f(x).len();
    let mut j = DMatrix::zeros(rows, x.len());
    let mut probe = x.clone();
    for i in 0..x.len() {
        if !free[i] {
            continue;
        }
        let h = 1e-6 * x[i].abs().max(1.0);
        probe[i] = x[i] + h;
        let plus = f(&probe);
        probe[i] = x[i] - h;
        let minus = f(&probe);
        probe[i] = x[i];
        j.set_column(i, &((plus - minus) / (2.0 * h)));
    }
    j
}

/// What the Jacobian says about observability.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observability {
    /// Free parameters no residual depends on.
    pub zero_columns: Vec<usize>,
    /// Groups of free parameters that together span a near-null direction (eigenvalue of the
    /// normalised `JᵀJ` below the threshold); each lists the parameters with a weight of at
    /// least 0.2 in that direction.
    pub null_groups: Vec<Vec<usize>>,
}

/// The rank check: zero columns, then the near-null directions of `JᵀJ` normalised to a
/// unit diagonal (a correlation matrix, so the threshold is free of units).
pub fn observability(j: &DMatrix<f64>, free: &[bool], threshold: f64) -> Observability {
    let norms: Vec<f64> = (0..j.ncols()).map(|i| j.column(i).norm()).collect();
    let largest = norms.iter().copied().fold(0.0, f64::max);
    let mut out = Observability::default();
    let mut kept = Vec::new();
    for i in 0..j.ncols() {
        if !free[i] {
            continue;
        }
        if !norms[i].is_finite() || norms[i] <= 1e-12 * largest {
            out.zero_columns.push(i);
        } else {
            kept.push(i);
        }
    }
    if kept.len() < 2 {
        return out;
    }
    let mut normalised = DMatrix::zeros(j.nrows(), kept.len());
    for (k, i) in kept.iter().enumerate() {
        normalised.set_column(k, &(j.column(*i) / norms[*i]));
    }
    let m = normalised.transpose() * &normalised;
    let eigen = SymmetricEigen::new(m);
    for (k, value) in eigen.eigenvalues.iter().enumerate() {
        if *value < threshold {
            let v = eigen.eigenvectors.column(k);
            let group: Vec<usize> = kept
                .iter()
                .enumerate()
                .filter(|(c, _)| v[*c].abs() >= 0.2)
                .map(|(_, i)| *i)
                .collect();
            if !group.is_empty() {
                out.null_groups.push(group);
            }
        }
    }
    out
}

/// `(JᵀJ)⁻¹` over the free parameters, placed in an `n × n` matrix (zeros elsewhere);
/// `None` when `JᵀJ` is not positive definite.
pub fn covariance(j: &DMatrix<f64>, free: &[bool]) -> Option<DMatrix<f64>> {
    let index: Vec<usize> = (0..free.len()).filter(|i| free[*i]).collect();
    let sub = j.select_columns(&index);
    let information = sub.transpose() * sub;
    let inverse = information.cholesky()?.inverse();
    let mut out = DMatrix::zeros(free.len(), free.len());
    for (a, i) in index.iter().enumerate() {
        for (b, k) in index.iter().enumerate() {
            out[(*i, *k)] = inverse[(a, b)];
        }
    }
    Some(out)
}

/// The outcome of [`levenberg_marquardt`].
#[derive(Clone, Debug, PartialEq)]
pub struct LmResult {
    /// The parameters at the end.
    pub x: DVector<f64>,
    /// The cost `½|r|²` at the end.
    pub cost: f64,
    /// Iterations taken (Jacobian evaluations).
    pub iterations: usize,
}

/// Minimises `½|f(x)|²` over the free parameters from `x`. Stops when a step lowers the
/// cost by less than a relative 1e-15 (or moves less than 1e-12 of `|x|`), when no damping
/// lowers it, or after `max_iterations`.
pub fn levenberg_marquardt(
    f: &impl Fn(&DVector<f64>) -> DVector<f64>,
    mut x: DVector<f64>,
    free: &[bool],
    max_iterations: usize,
) -> LmResult {
    let index: Vec<usize> = (0..free.len()).filter(|i| free[*i]).collect();
    let cost_of = |r: &DVector<f64>| 0.5 * r.norm_squared();
    let mut r = f(&x);
    let mut cost = cost_of(&r);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let j = jacobian(f, &x, free).select_columns(&index);
        let jt = j.transpose();
        let h = &jt * &j;
        let g = &jt * &r;
        if g.amax() <= 1e-12 * (1.0 + cost) {
            break;
        }
        let floor = 1e-12 * h.diagonal().amax().max(1e-300);
        let mut improved = false;
        for _ in 0..30 {
            let mut a = h.clone();
            for k in 0..index.len() {
                a[(k, k)] += lambda * h[(k, k)].max(floor);
            }
            let Some(cholesky) = a.cholesky() else {
                lambda *= 4.0;
                continue;
            };
            let delta = cholesky.solve(&(-&g));
            let mut candidate = x.clone();
            for (k, i) in index.iter().enumerate() {
                candidate[*i] += delta[k];
            }
            let r_new = f(&candidate);
            let cost_new = cost_of(&r_new);
            if cost_new.is_finite() && cost_new < cost {
                let step = delta.norm();
                let scale = x.norm() + 1e-9;
                let decrease = (cost - cost_new) / cost.max(1e-300);
                x = candidate;
                r = r_new;
                cost = cost_new;
                lambda = (lambda / 3.0).max(1e-12);
                improved = true;
                if step <= 1e-12 * scale || decrease <= 1e-15 {
                    return LmResult {
                        x,
                        cost,
                        iterations,
                    };
                }
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    LmResult {
        x,
        cost,
        iterations,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn fits_the_rosenbrock_valley_and_a_hand_computed_line() {
        // Rosenbrock as least squares: r = (10 (y − x²), 1 − x); minimum at (1, 1).
        let f = |v: &DVector<f64>| DVector::from_vec(vec![10.0 * (v[1] - v[0] * v[0]), 1.0 - v[0]]);
        let out = levenberg_marquardt(&f, DVector::from_vec(vec![-1.2, 1.0]), &[true, true], 200);
        assert!(
            (out.x[0] - 1.0).abs() < 1e-8 && (out.x[1] - 1.0).abs() < 1e-8,
            "{:?}",
            out.x
        );

        // A line through (0, 1), (1, 3), (2, 4): by hand a = 1.5, b = 7/6; cov = (AᵀA)⁻¹
        // with AᵀA = [[5, 3], [3, 3]]: var(a) = 3/6 = 0.5, var(b) = 5/6.
        let line = |v: &DVector<f64>| {
            DVector::from_vec(vec![v[1] - 1.0, v[0] + v[1] - 3.0, 2.0 * v[0] + v[1] - 4.0])
        };
        let out = levenberg_marquardt(&line, DVector::zeros(2), &[true, true], 50);
        assert!(
            (out.x[0] - 1.5).abs() < 1e-9 && (out.x[1] - 7.0 / 6.0).abs() < 1e-9,
            "{:?} {:?}",
            out.x,
            out.iterations
        );
        let j = jacobian(&line, &out.x, &[true, true]);
        let c = covariance(&j, &[true, true]).unwrap();
        assert!((c[(0, 0)] - 0.5).abs() < 1e-6 && (c[(1, 1)] - 5.0 / 6.0).abs() < 1e-6);
    }

    #[test]
    fn the_rank_check_names_a_flat_and_a_confounded_parameter() {
        // r depends on a + b only, not on c.
        let f = |v: &DVector<f64>| DVector::from_vec(vec![v[0] + v[1] - 1.0, 2.0 * (v[0] + v[1])]);
        let free = [true, true, true];
        let j = jacobian(&f, &DVector::zeros(3), &free);
        let o = observability(&j, &free, 1e-4);
        assert_eq!(o.zero_columns, vec![2]);
        assert_eq!(o.null_groups, vec![vec![0, 1]]);
    }
}
