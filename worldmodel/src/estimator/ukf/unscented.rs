//! The unscented transform and the Kalman steps on run-time sized nalgebra matrices:
//! Merwe scaled sigma points, angle components averaged relative to sigma point 0 and
//! their residuals wrapped, covariances kept symmetric, a failed Cholesky an error (the
//! caller keeps its last good state: every step works on a copy).

use std::f64::consts::PI;

use nalgebra::{DMatrix, DVector};

/// Parameters of the Merwe scaled sigma points (van der Merwe 2004): spread `alpha`,
/// prior-knowledge `beta` (2 is optimal for Gaussians), secondary scaling `kappa`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UkfParameters {
    /// Spread of the sigma points around the mean, `0 < alpha ≤ 1`.
    pub alpha: f64,
    /// Weight of the zero-th point in the covariance (2 for Gaussians).
    pub beta: f64,
    /// Secondary scaling (`3 − n` or 0 are usual).
    pub kappa: f64,
    /// Most linearisations of one update (1: the plain UKF update; more: iterated about
    /// the posterior mean when the innovation is improbable or the posterior does not
    /// explain the measurement, see the estimator's docs).
    pub max_iterations: usize,
}

impl Default for UkfParameters {
    /// `alpha = 0.5, beta = 2, kappa = 0`, at most 10 linearisations per update.
    fn default() -> Self {
        Self {
            alpha: 0.5,
            beta: 2.0,
            kappa: 0.0,
            max_iterations: 10,
        }
    }
}

/// Weights of the `2n + 1` sigma points of an `n`-dimensional state.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Weights {
    /// Mean weights (sum to one).
    pub mean: Vec<f64>,
    /// Covariance weights.
    pub covariance: Vec<f64>,
    /// `√(n + λ)`: the scale of the covariance's square root.
    pub gamma: f64,
}

impl UkfParameters {
    /// The weights for an `n`-dimensional state.
    pub(crate) fn weights(&self, n: usize) -> Weights {
        let nf = n as f64;
        let lambda = self.alpha * self.alpha * (nf + self.kappa) - nf;
        let w0 = lambda / (nf + lambda);
        let wi = 1.0 / (2.0 * (nf + lambda));
        let mut mean = vec![wi; 2 * n + 1];
        let mut covariance = mean.clone();
        mean[0] = w0;
        covariance[0] = w0 + 1.0 - self.alpha * self.alpha + self.beta;
        Weights {
            mean,
            covariance,
            gamma: (nf + lambda).sqrt(),
        }
    }
}

/// `a` wrapped into `(−π, π]`.
pub(crate) fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// A Gaussian belief: mean and covariance, with the components that are angles.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Gaussian {
    pub mean: DVector<f64>,
    pub covariance: DMatrix<f64>,
}

impl Default for Gaussian {
    /// The empty belief (no variables; no allocation).
    fn default() -> Self {
        Self {
            mean: DVector::zeros(0),
            covariance: DMatrix::zeros(0, 0),
        }
    }
}

/// Why a step failed; the caller turns it into a typed error naming the filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StepError {
    /// A Cholesky factorisation failed (state or innovation covariance).
    NotPositiveDefinite,
    /// A non-finite number came out.
    NonFinite,
}

/// The sigma points of `g` as columns: `x`, `x + γ·Lᵢ`, `x − γ·Lᵢ` with `P = L·Lᵀ`.
pub(crate) fn sigma_points(g: &Gaussian, w: &Weights) -> Result<DMatrix<f64>, StepError> {
    let n = g.mean.len();
    let l = g
        .covariance
        .clone()
        .cholesky()
        .ok_or(StepError::NotPositiveDefinite)?
        .unpack();
    let mut points = DMatrix::zeros(n, 2 * n + 1);
    for c in 0..2 * n + 1 {
        points.set_column(c, &g.mean);
    }
    for i in 0..n {
        for r in 0..n {
            let d = w.gamma * l[(r, i)];
            points[(r, 1 + i)] += d;
            points[(r, 1 + n + i)] -= d;
        }
    }
    Ok(points)
}

/// The weighted mean of the columns of `points`; angle rows relative to column 0:
/// `a₀ + Σ wᵢ·wrap(aᵢ − a₀)`, wrapped.
pub(crate) fn weighted_mean(points: &DMatrix<f64>, w: &Weights, angles: &[bool]) -> DVector<f64> {
    let (m, k) = points.shape();
    let mut mean = DVector::zeros(m);
    for r in 0..m {
        let angle = angles.get(r).copied().unwrap_or(false);
        if angle {
            let a0 = points[(r, 0)];
            let mut s = 0.0;
            for c in 0..k {
                s += w.mean[c] * wrap_angle(points[(r, c)] - a0);
            }
            mean[r] = wrap_angle(a0 + s);
        } else {
            let mut s = 0.0;
            for c in 0..k {
                s += w.mean[c] * points[(r, c)];
            }
            mean[r] = s;
        }
    }
    mean
}

/// `(P + Pᵀ) / 2`.
pub(crate) fn symmetrize(p: &mut DMatrix<f64>) {
    let n = p.nrows();
    for r in 0..n {
        for c in r + 1..n {
            let v = 0.5 * (p[(r, c)] + p[(c, r)]);
            p[(r, c)] = v;
            p[(c, r)] = v;
        }
    }
}

/// The unscented transform of `g` through `f`, which writes the `m` outputs of one sigma
/// point: the mean and covariance of the transformed points (angle rows as in
/// [`weighted_mean`]).
#[cfg(test)]
pub(crate) fn unscented_transform(
    g: &Gaussian,
    w: &Weights,
    angles_out: &[bool],
    m: usize,
    mut f: impl FnMut(&[f64], &mut [f64]),
) -> Result<Gaussian, StepError> {
    let n = g.mean.len();
    let mut ws = Workspace::default();
    sigma_points_into(g, w, &mut ws)?;
    let k = 2 * n + 1;
    let mut out = DMatrix::zeros(m, k);
    for c in 0..k {
        f(
            &ws.points.as_slice()[c * n..(c + 1) * n],
            &mut out.as_mut_slice()[c * m..(c + 1) * m],
        );
    }
    let mut y = Gaussian {
        mean: DVector::zeros(m),
        covariance: DMatrix::zeros(m, m),
    };
    mean_into(&out, w, angles_out, &mut y.mean);
    spread_into(&mut out, &y.mean, w, angles_out, &mut y.covariance);
    Ok(y)
}

/// Turns the columns of `points` into their deviations from `mean` (angle rows wrapped)
/// and writes `Σ wᵢ·dᵢ·dᵢᵀ` (symmetric) into `covariance`.
fn spread_into(
    points: &mut DMatrix<f64>,
    mean: &DVector<f64>,
    w: &Weights,
    angles: &[bool],
    covariance: &mut DMatrix<f64>,
) {
    let (n, k) = points.shape();
    for c in 0..k {
        for r in 0..n {
            let d = points[(r, c)] - mean[r];
            points[(r, c)] = if angles.get(r).copied().unwrap_or(false) {
                wrap_angle(d)
            } else {
                d
            };
        }
    }
    reshape(covariance, n, n);
    for i in 0..n {
        for j in 0..=i {
            let mut v = 0.0;
            for c in 0..k {
                v += w.covariance[c] * points[(i, c)] * points[(j, c)];
            }
            covariance[(i, j)] = v;
            covariance[(j, i)] = v;
        }
    }
}

/// The prediction step on a copy ([`predict_in_place`] with `q` the noise of the step).
#[cfg(test)]
pub(crate) fn predict(
    g: &Gaussian,
    w: &Weights,
    angles: &[bool],
    q: &DVector<f64>,
    f: impl FnMut(&mut [f64]),
) -> Result<Gaussian, StepError> {
    let mut out = g.clone();
    predict_in_place(&mut out, w, angles, q, 1.0, &mut Workspace::default(), f)?;
    Ok(out)
}

/// Statistical linearisation of `h` about `g`: the mean residual `ẑ`, the cross
/// covariance `Ψ = Σ wᵢ (χᵢ − x)(zᵢ − ẑ)ᵀ` and `Φ = Σ wᵢ (zᵢ − ẑ)(zᵢ − ẑ)ᵀ`.
fn linearize(
    g: &Gaussian,
    w: &Weights,
    angles: &[bool],
    m: usize,
    h: &mut impl FnMut(&[f64], &mut [f64]),
) -> Result<Linearization, StepError> {
    let n = g.mean.len();
    let points = sigma_points(g, w)?;
    let k = points.ncols();
    let mut z: DMatrix<f64> = DMatrix::zeros(m, k);
    for c in 0..k {
        h(points.column(c).as_slice(), z.column_mut(c).as_mut_slice());
    }
    // Residuals in the measurement chart are small near the measurement: a plain mean.
    let z_mean = weighted_mean(&z, w, &[]);
    for c in 0..k {
        for row in 0..m {
            z[(row, c)] -= z_mean[row];
        }
    }
    let dz = z;
    // The state residuals of the sigma points are ±γ·Lᵢ (zero for point 0).
    let mut dx = points;
    for c in 0..k {
        for row in 0..n {
            let d = dx[(row, c)] - g.mean[row];
            dx[(row, c)] = if angles.get(row).copied().unwrap_or(false) {
                wrap_angle(d)
            } else {
                d
            };
        }
    }
    let mut dz_weighted = dz.clone();
    for (c, wc) in w.covariance.iter().enumerate() {
        dz_weighted.column_mut(c).scale_mut(*wc);
    }
    let mut phi = &dz_weighted * dz.transpose();
    symmetrize(&mut phi);
    let psi = &dx * dz_weighted.transpose();
    Ok(Linearization { z_mean, psi, phi })
}

/// What [`linearize`] gives.
struct Linearization {
    /// The mean residual `ẑ`.
    z_mean: DVector<f64>,
    /// `Σ wᵢ (χᵢ − x)(zᵢ − ẑ)ᵀ`.
    psi: DMatrix<f64>,
    /// `Σ wᵢ (zᵢ − ẑ)(zᵢ − ẑ)ᵀ`.
    phi: DMatrix<f64>,
}

/// The Kalman step of the prior `g` for a predicted residual `z_mean` (the measured value
/// is zero in the chart), cross covariance `pxz` and innovation covariance `s`; with the
/// normalised innovation squared.
fn kalman_step(
    g: &Gaussian,
    angles: &[bool],
    z_mean: &DVector<f64>,
    pxz: &DMatrix<f64>,
    mut s: DMatrix<f64>,
) -> Result<(Gaussian, f64), StepError> {
    symmetrize(&mut s);
    let chol = s.cholesky().ok_or(StepError::NotPositiveDefinite)?;
    // Kᵀ = S⁻¹ Pxzᵀ; x⁺ = x + K·(0 − ẑ); P⁺ = P − K S Kᵀ = P − Pxz·Kᵀ.
    let mut gain_t = pxz.transpose();
    chol.solve_mut(&mut gain_t);
    let nis = z_mean.dot(&chol.solve(z_mean));
    let mut mean = g.mean.clone();
    mean.gemv_tr(-1.0, &gain_t, z_mean, 1.0);
    for (i, a) in angles.iter().enumerate().take(mean.len()) {
        if *a {
            mean[i] = wrap_angle(mean[i]);
        }
    }
    let mut covariance = g.covariance.clone();
    covariance.gemm(-1.0, pxz, &gain_t, 1.0);
    symmetrize(&mut covariance);
    Ok((Gaussian { mean, covariance }, nis))
}

/// The reusable buffers of the Kalman steps: once they have grown to a filter's sizes a
/// predict and an update allocate nothing.
#[derive(Clone, Debug)]
pub(crate) struct Workspace {
    /// A lower Cholesky factor (state or innovation covariance).
    l: DMatrix<f64>,
    /// Sigma points, one per column.
    points: DMatrix<f64>,
    /// Residuals of the sigma points, then their deviations from the mean residual.
    z: DMatrix<f64>,
    /// The deviations scaled by the covariance weights.
    zw: DMatrix<f64>,
    z_mean: DVector<f64>,
    /// The innovation covariance, then its Cholesky factor.
    s: DMatrix<f64>,
    /// The cross covariance `Σ wᵢ (χᵢ − x)(zᵢ − ẑ)ᵀ`.
    psi: DMatrix<f64>,
    /// `Kᵀ = S⁻¹ Ψᵀ`.
    gain_t: DMatrix<f64>,
    tmp: DVector<f64>,
}

impl Default for Workspace {
    fn default() -> Self {
        Self {
            l: DMatrix::zeros(0, 0),
            points: DMatrix::zeros(0, 0),
            z: DMatrix::zeros(0, 0),
            zw: DMatrix::zeros(0, 0),
            z_mean: DVector::zeros(0),
            s: DMatrix::zeros(0, 0),
            psi: DMatrix::zeros(0, 0),
            gain_t: DMatrix::zeros(0, 0),
            tmp: DVector::zeros(0),
        }
    }
}

/// Gives `m` the shape `rows × cols`, reusing its buffer (contents unspecified when the
/// shape changed, kept otherwise).
pub(crate) fn reshape(m: &mut DMatrix<f64>, rows: usize, cols: usize) {
    if m.shape() != (rows, cols) {
        let mut v: Vec<f64> = std::mem::replace(m, DMatrix::zeros(0, 0)).data.into();
        v.clear();
        v.resize(rows * cols, 0.0);
        *m = DMatrix::from_vec(rows, cols, v);
    }
}

fn reshape_vector(v: &mut DVector<f64>, rows: usize) {
    if v.len() != rows {
        let mut data: Vec<f64> = std::mem::replace(v, DVector::zeros(0)).data.into();
        data.clear();
        data.resize(rows, 0.0);
        *v = DVector::from_vec(data);
    }
}

/// `dst = src`, reusing `dst`'s buffers.
pub(crate) fn assign(dst: &mut Gaussian, src: &Gaussian) {
    let n = src.mean.len();
    reshape_vector(&mut dst.mean, n);
    reshape(&mut dst.covariance, n, n);
    dst.mean.copy_from(&src.mean);
    dst.covariance.copy_from(&src.covariance);
}

/// The lower Cholesky factor of the symmetric `a` (its lower triangle is read) into `l`
/// (upper triangle zero); `false` when `a` is not positive definite.
fn cholesky_into(a: &DMatrix<f64>, l: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    reshape(l, n, n);
    l.copy_from(a);
    cholesky_in_place(l)
}

/// [`cholesky_into`] in place.
fn cholesky_in_place(l: &mut DMatrix<f64>) -> bool {
    let n = l.nrows();
    for j in 0..n {
        let mut d = l[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        // Also refuses NaN.
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let djj = d.sqrt();
        l[(j, j)] = djj;
        for i in j + 1..n {
            let mut v = l[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = v / djj;
        }
        for i in 0..j {
            l[(i, j)] = 0.0;
        }
    }
    true
}

/// Solves `L·Lᵀ·x = b` in place for every column of `b` (`l` from [`cholesky_into`]).
fn cholesky_solve(l: &DMatrix<f64>, b: &mut [f64], cols: usize) {
    let n = l.nrows();
    for c in 0..cols {
        let x = &mut b[c * n..(c + 1) * n];
        for i in 0..n {
            let mut v = x[i];
            for k in 0..i {
                v -= l[(i, k)] * x[k];
            }
            x[i] = v / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for k in i + 1..n {
                v -= l[(k, i)] * x[k];
            }
            x[i] = v / l[(i, i)];
        }
    }
}

/// The sigma points of `g` into `ws.points` (as [`sigma_points`]).
fn sigma_points_into(g: &Gaussian, w: &Weights, ws: &mut Workspace) -> Result<(), StepError> {
    let n = g.mean.len();
    if !cholesky_into(&g.covariance, &mut ws.l) {
        return Err(StepError::NotPositiveDefinite);
    }
    reshape(&mut ws.points, n, 2 * n + 1);
    for c in 0..2 * n + 1 {
        ws.points.column_mut(c).copy_from(&g.mean);
    }
    for i in 0..n {
        for r in i..n {
            let d = w.gamma * ws.l[(r, i)];
            ws.points[(r, 1 + i)] += d;
            ws.points[(r, 1 + n + i)] -= d;
        }
    }
    Ok(())
}

/// The prediction step in place: the unscented transform of `g` through the transition
/// `f` (in place on each sigma point), plus the additive process noise `q_rate·dt_secs`
/// on the diagonal. On an error `g` is unspecified (the caller works on a copy).
pub(crate) fn predict_in_place(
    g: &mut Gaussian,
    w: &Weights,
    angles: &[bool],
    q_rate: &DVector<f64>,
    dt_secs: f64,
    ws: &mut Workspace,
    mut f: impl FnMut(&mut [f64]),
) -> Result<(), StepError> {
    let n = g.mean.len();
    let k = 2 * n + 1;
    sigma_points_into(g, w, ws)?;
    let data = ws.points.as_mut_slice();
    for c in 0..k {
        f(&mut data[c * n..(c + 1) * n]);
    }
    mean_into(&ws.points, w, angles, &mut g.mean);
    spread_into(&mut ws.points, &g.mean, w, angles, &mut g.covariance);
    for i in 0..q_rate.len().min(n) {
        g.covariance[(i, i)] += q_rate[i] * dt_secs;
    }
    finite_ref(g)
}

/// The weighted mean of the columns of `points` into `out` (as [`weighted_mean`]).
fn mean_into(points: &DMatrix<f64>, w: &Weights, angles: &[bool], out: &mut DVector<f64>) {
    let (m, k) = points.shape();
    reshape_vector(out, m);
    for r in 0..m {
        if angles.get(r).copied().unwrap_or(false) {
            let a0 = points[(r, 0)];
            let mut s = 0.0;
            for c in 0..k {
                s += w.mean[c] * wrap_angle(points[(r, c)] - a0);
            }
            out[r] = wrap_angle(a0 + s);
        } else {
            let mut s = 0.0;
            for c in 0..k {
                s += w.mean[c] * points[(r, c)];
            }
            out[r] = s;
        }
    }
}

/// [`linearize`] into the workspace: `ws.z_mean`, `ws.psi`, and `Φ` in `ws.s`.
fn linearize_into(
    g: &Gaussian,
    w: &Weights,
    angles: &[bool],
    m: usize,
    h: &mut impl FnMut(&[f64], &mut [f64]),
    ws: &mut Workspace,
) -> Result<(), StepError> {
    let n = g.mean.len();
    sigma_points_into(g, w, ws)?;
    let k = 2 * n + 1;
    reshape(&mut ws.z, m, k);
    {
        let points = ws.points.as_slice();
        let z = ws.z.as_mut_slice();
        for c in 0..k {
            h(&points[c * n..(c + 1) * n], &mut z[c * m..(c + 1) * m]);
        }
    }
    // Residuals in the measurement chart are small near the measurement: a plain mean.
    mean_into(&ws.z, w, &[], &mut ws.z_mean);
    reshape(&mut ws.zw, m, k);
    for c in 0..k {
        for r in 0..m {
            let d = ws.z[(r, c)] - ws.z_mean[r];
            ws.z[(r, c)] = d;
            ws.zw[(r, c)] = d * w.covariance[c];
        }
    }
    // The state residuals of the sigma points (wrapped for angles), in place.
    for c in 0..k {
        for r in 0..n {
            let d = ws.points[(r, c)] - g.mean[r];
            ws.points[(r, c)] = if angles.get(r).copied().unwrap_or(false) {
                wrap_angle(d)
            } else {
                d
            };
        }
    }
    reshape(&mut ws.s, m, m);
    for i in 0..m {
        for j in 0..=i {
            let mut v = 0.0;
            for c in 0..k {
                v += ws.zw[(i, c)] * ws.z[(j, c)];
            }
            ws.s[(i, j)] = v;
            ws.s[(j, i)] = v;
        }
    }
    reshape(&mut ws.psi, n, m);
    for i in 0..n {
        for j in 0..m {
            let mut v = 0.0;
            for c in 0..k {
                v += ws.points[(i, c)] * ws.zw[(j, c)];
            }
            ws.psi[(i, j)] = v;
        }
    }
    Ok(())
}

/// The Kalman step of `prior` into `post` from the workspace's linearisation, `S = Φ + R`;
/// returns the normalised innovation squared.
fn kalman_step_into(
    prior: &Gaussian,
    post: &mut Gaussian,
    angles: &[bool],
    r: &DMatrix<f64>,
    ws: &mut Workspace,
) -> Result<f64, StepError> {
    let (n, m) = ws.psi.shape();
    ws.s += r;
    symmetrize(&mut ws.s);
    // S is symmetric by construction; its lower triangle is what the factor reads.
    if !cholesky_in_place(&mut ws.s) {
        return Err(StepError::NotPositiveDefinite);
    }
    // Kᵀ = S⁻¹ Ψᵀ; x⁺ = x + K·(0 − ẑ); P⁺ = P − K S Kᵀ = P − Ψ·Kᵀ.
    reshape(&mut ws.gain_t, m, n);
    ws.psi.transpose_to(&mut ws.gain_t);
    cholesky_solve(&ws.s, ws.gain_t.as_mut_slice(), n);
    reshape_vector(&mut ws.tmp, m);
    ws.tmp.copy_from(&ws.z_mean);
    cholesky_solve(&ws.s, ws.tmp.as_mut_slice(), 1);
    let nis = ws.z_mean.dot(&ws.tmp);
    assign(post, prior);
    for i in 0..n {
        let mut v = post.mean[i];
        for j in 0..m {
            v -= ws.gain_t[(j, i)] * ws.z_mean[j];
        }
        post.mean[i] = if angles.get(i).copied().unwrap_or(false) {
            wrap_angle(v)
        } else {
            v
        };
    }
    for i in 0..n {
        for j in 0..=i {
            let mut a = 0.0;
            let mut b = 0.0;
            for c in 0..m {
                a += ws.psi[(i, c)] * ws.gain_t[(c, j)];
                b += ws.psi[(j, c)] * ws.gain_t[(c, i)];
            }
            let v = 0.5 * ((post.covariance[(i, j)] - a) + (post.covariance[(j, i)] - b));
            post.covariance[(i, j)] = v;
            post.covariance[(j, i)] = v;
        }
    }
    Ok(nis)
}

/// The update step with measurement residuals: `h` writes, for the state of one sigma
/// point, the residual `h(x) ⊖ z` of every measurement (angles wrapped, in a chart centred
/// at the measured value, so the measured value is zero). `r` is the measurement noise
/// covariance in that chart. The posterior goes to `post`; on an error `post` is
/// unspecified (the caller keeps its last good state).
///
/// When the innovation is improbable (normalised innovation squared above
/// `m + 4·√(2m)`, as after a prior far from the truth), or the posterior mean does not
/// explain the measurement (`zᵀR⁻¹z` of its residual above the same bound, as when a wide
/// prior is carried through angles: the sigma points' chord is far from the slope), the
/// update is iterated: `h` is linearised about the current posterior mean with sigma points
/// at `ε = 0.01` of the prior's spread (its slope there) and the *prior* updated again with
/// that linearisation (the iterated Kalman update, Gauss–Newton on the MAP problem), at most
/// `max_iterations` times in all. On a linear `h` every iteration gives the plain Kalman
/// update.
///
/// `gate` lists the measurements (consecutive row ranges) that may be refused as outliers:
/// when a gated one's own normalised innovation squared, `zᵢᵀ (Φᵢᵢ + Rᵢᵢ)⁻¹ zᵢ` over its
/// rows, exceeds [`outlier_bound`] of its row count, its index goes to `rejected` and
/// nothing is updated (`post` unspecified): the caller updates again without it. Every
/// measurement above the bound, gated or not, is listed in `improbable`.
#[allow(clippy::too_many_arguments)] // the step's inputs, its output and its buffers
pub(crate) fn update_into(
    g: &Gaussian,
    post: &mut Gaussian,
    w: &Weights,
    angles: &[bool],
    r: &DMatrix<f64>,
    max_iterations: usize,
    mut gate: Gate<'_>,
    ws: &mut Workspace,
    mut h: impl FnMut(&[f64], &mut [f64]),
) -> Result<(), StepError> {
    let m = r.nrows();
    linearize_into(g, w, angles, m, &mut h, ws)?;
    gate.check(&ws.s, r, &ws.z_mean);
    if !gate.rejected.is_empty() {
        return Ok(());
    }
    let nis = kalman_step_into(g, post, angles, r, ws)?;
    let gate = m as f64 + 4.0 * (2.0 * m as f64).sqrt();
    // A linear update leaves a posterior mean that explains the measurement about as well
    // as its noise allows; a strongly curved `h` (a wide prior through angles) may not.
    let poor = nis <= gate && !explains(post, r, gate, &mut h, ws);
    if nis > gate || poor {
        for _ in 1..max_iterations {
            // Linearised about the current posterior mean with sigma points close to it (the
            // prior covariance shrunk by ε²): the slope of `h` there, not a chord across the
            // prior's spread (an iterated Kalman update, Gauss–Newton on the MAP problem).
            let lin_at = Gaussian {
                mean: post.mean.clone(),
                covariance: &g.covariance * (LINEARIZATION_SPREAD * LINEARIZATION_SPREAD),
            };
            let Linearization {
                z_mean: z_j,
                psi,
                phi,
            } = linearize(&lin_at, w, angles, m, &mut h)?;
            // A = Ψᵀ P_j⁻¹, Ω = Φ − A P_j Aᵀ = Φ − Ψᵀ P_j⁻¹ Ψ.
            let chol_j = lin_at
                .covariance
                .clone()
                .cholesky()
                .ok_or(StepError::NotPositiveDefinite)?;
            let a_t = chol_j.solve(&psi);
            let a = a_t.transpose();
            let omega = &phi - psi.transpose() * &a_t;
            // The linearised residual at the prior mean: ẑ_j + A·(x̄ ⊖ x_j).
            let mut dx = &g.mean - &post.mean;
            for (i, is_angle) in angles.iter().enumerate().take(dx.len()) {
                if *is_angle {
                    dx[i] = wrap_angle(dx[i]);
                }
            }
            let z_prior = &z_j + &a * &dx;
            let pxz_prior = &g.covariance * &a_t;
            let s = &a * &pxz_prior + omega + r;
            let (next, _) = kalman_step(g, angles, &z_prior, &pxz_prior, s)?;
            let mut step = &next.mean - &post.mean;
            for (i, is_angle) in angles.iter().enumerate().take(step.len()) {
                if *is_angle {
                    step[i] = wrap_angle(step[i]);
                }
            }
            let chol_next = next
                .covariance
                .clone()
                .cholesky()
                .ok_or(StepError::NotPositiveDefinite)?;
            let moved = step.dot(&chol_next.solve(&step));
            *post = next;
            if moved < 1e-6 {
                break;
            }
        }
    }
    if !cholesky_into(&post.covariance, &mut ws.l) {
        return Err(StepError::NotPositiveDefinite);
    }
    finite_ref(post)
}

/// Which measurements of a joint update may be refused as outliers, and where the refused
/// ones are reported.
pub(crate) struct Gate<'a> {
    /// Per measurement, in row order: its number of rows and whether it is gated.
    pub rows: &'a [(usize, bool)],
    /// The indices (into `rows`) of the measurements refused.
    pub rejected: &'a mut Vec<usize>,
    /// The indices of every measurement above the bound, gated or not.
    pub improbable: &'a mut Vec<usize>,
}

impl Gate<'_> {
    /// Fills `rejected` from the linearisation: `phi` the predicted residual covariance Φ,
    /// `z` the predicted residual (expected minus measured) of every row.
    fn check(&mut self, phi: &DMatrix<f64>, r: &DMatrix<f64>, z: &DVector<f64>) {
        self.rejected.clear();
        self.improbable.clear();
        let mut start = 0;
        for (i, &(rows, gated)) in self.rows.iter().enumerate() {
            if let Some(nis) = block_nis(phi, r, z, start, rows)
                && nis > outlier_bound(rows)
            {
                self.improbable.push(i);
                if gated {
                    self.rejected.push(i);
                }
            }
            start += rows;
        }
    }
}

/// `zᵀ (Φ + R)⁻¹ z` over rows `start..start + rows` (`None`: not positive definite, or more
/// than 6 rows: not gated). On the stack: no allocation.
fn block_nis(
    phi: &DMatrix<f64>,
    r: &DMatrix<f64>,
    z: &DVector<f64>,
    start: usize,
    rows: usize,
) -> Option<f64> {
    const MAX: usize = 6;
    if rows == 0 || rows > MAX || start + rows > z.len() {
        return None;
    }
    // Cholesky of the block, then ‖L⁻¹ z‖².
    let mut l = [[0.0_f64; MAX]; MAX];
    for i in 0..rows {
        for j in 0..=i {
            let mut v = phi[(start + i, start + j)] + r[(start + i, start + j)];
            for (a, b) in l[i].iter().zip(&l[j]).take(j) {
                v -= a * b;
            }
            if i == j {
                if !(v > 0.0 && v.is_finite()) {
                    return None;
                }
                l[i][i] = v.sqrt();
            } else {
                l[i][j] = v / l[j][j];
            }
        }
    }
    let mut y = [0.0_f64; MAX];
    let mut nis = 0.0;
    for i in 0..rows {
        let mut v = z[start + i];
        for (a, b) in l[i].iter().zip(&y).take(i) {
            v -= a * b;
        }
        y[i] = v / l[i][i];
        nis += y[i] * y[i];
    }
    Some(nis)
}

/// The outlier bound of a measurement with `rows` rows: the χ² quantile of probability
/// 1 − 10⁻⁶ with `rows` degrees of freedom, by the Wilson–Hilferty cube
/// `k·(1 − 2/(9k) + z·√(2/(9k)))³`, `z = 4.7534` the standard normal 1 − 10⁻⁶ quantile
/// (it overstates the exact quantile a little: 27.5 against 23.9 for one row, 30.3 against
/// 27.6 for two, 32.8 against 30.7 for three, 39.7 against 38.3 for six). A Gaussian measurement consistent with its
/// filter exceeds it once in a million.
pub(crate) fn outlier_bound(rows: usize) -> f64 {
    const Z: f64 = 4.753_424_3;
    let k = rows as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + Z * a.sqrt()).powi(3)
}

/// The relative spread `ε` of the sigma points of an iterated update.
const LINEARIZATION_SPREAD: f64 = 0.01;

/// Whether the residual of `h` at the mean of `post` is probable under the noise `r`
/// (`zᵀ R⁻¹ z` at most `gate`).
fn explains(
    post: &Gaussian,
    r: &DMatrix<f64>,
    gate: f64,
    h: &mut impl FnMut(&[f64], &mut [f64]),
    ws: &mut Workspace,
) -> bool {
    let m = r.nrows();
    reshape_vector(&mut ws.tmp, m);
    h(post.mean.as_slice(), ws.tmp.as_mut_slice());
    reshape_vector(&mut ws.z_mean, m);
    ws.z_mean.copy_from(&ws.tmp);
    if !cholesky_into(r, &mut ws.l) {
        return false;
    }
    cholesky_solve(&ws.l, ws.tmp.as_mut_slice(), 1);
    ws.z_mean.dot(&ws.tmp) <= gate
}

fn finite_ref(g: &Gaussian) -> Result<(), StepError> {
    if g.mean
        .iter()
        .chain(g.covariance.iter())
        .all(|v| v.is_finite())
    {
        Ok(())
    } else {
        Err(StepError::NonFinite)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests
mod tests {
    use super::*;

    #[test]
    fn sigma_weights_sum_to_one() {
        for params in [
            UkfParameters::default(),
            UkfParameters {
                alpha: 1e-3,
                beta: 2.0,
                kappa: 0.0,
                max_iterations: 1,
            },
            UkfParameters {
                alpha: 1.0,
                beta: 0.0,
                kappa: 1.0,
                max_iterations: 1,
            },
        ] {
            for n in [1, 3, 6, 12] {
                let w = params.weights(n);
                let sum: f64 = w.mean.iter().sum();
                assert!((sum - 1.0).abs() < 1e-9, "n {n}: Σ mean weights = {sum}");
                // Merwe: Σ covariance weights = 1 + (1 − α² + β).
                let sum_c: f64 = w.covariance.iter().sum();
                let expected = 2.0 - params.alpha * params.alpha + params.beta;
                assert!(
                    (sum_c - expected).abs() < 1e-9,
                    "n {n}: Σ cov weights = {sum_c}"
                );
                assert_eq!(w.mean.len(), 2 * n + 1);
            }
        }
    }

    #[test]
    fn unscented_transform_of_a_linear_map_recovers_mean_and_covariance() {
        // y = A x + b: mean A μ + b, covariance A P Aᵀ (independent closed form).
        let mean = DVector::from_vec(vec![1.0, -2.0, 0.5]);
        let l = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.3, 0.5, 0.0, -0.2, 0.1, 0.7]);
        let p = &l * l.transpose();
        let a = DMatrix::from_row_slice(2, 3, &[2.0, -1.0, 0.5, 0.0, 3.0, 1.0]);
        let b = DVector::from_vec(vec![0.3, -0.7]);
        let g = Gaussian {
            mean: mean.clone(),
            covariance: p.clone(),
        };
        for params in [
            UkfParameters::default(),
            UkfParameters {
                alpha: 1.0,
                beta: 2.0,
                kappa: 0.0,
                max_iterations: 1,
            },
        ] {
            let w = params.weights(3);
            let y = unscented_transform(&g, &w, &[false, false], 2, |x, y| {
                let x = DVector::from_column_slice(x);
                y.copy_from_slice((&a * x + &b).as_slice());
            })
            .unwrap();
            let expected_mean = &a * &mean + &b;
            let expected_cov = &a * &p * a.transpose();
            assert!((y.mean - expected_mean).amax() < 1e-12);
            assert!((y.covariance - expected_cov).amax() < 1e-12);
        }
    }

    #[test]
    fn angle_mean_relative_to_point_zero_stays_near_pi() {
        // Yaw near π with a large spread and a strongly negative zero-th weight: the mean
        // stays at the true mean (≈ 3.1), where an atan2 of weighted sines/cosines flips.
        // α = 0.5, n = 1: w₀ = −3, γ = 0.5; σ = 2 rad puts the outer points 1 rad away.
        let g = Gaussian {
            mean: DVector::from_vec(vec![3.1]),
            covariance: DMatrix::from_element(1, 1, 4.0),
        };
        let w = UkfParameters::default().weights(1);
        assert!((w.mean[0] + 3.0).abs() < 1e-12);
        let y = unscented_transform(&g, &w, &[true], 1, |x, y| y[0] = wrap_angle(x[0])).unwrap();
        assert!((y.mean[0] - 3.1).abs() < 1e-12, "mean {}", y.mean[0]);
        assert!((y.covariance[(0, 0)] - 4.0).abs() < 1e-12);
        // The atan2 mean of the same points and weights, for contrast: it is far off.
        let points = sigma_points(&g, &w).unwrap();
        let (s, c) = (0..3).fold((0.0, 0.0), |(s, c), i| {
            let a = wrap_angle(points[(0, i)]);
            (s + w.mean[i] * a.sin(), c + w.mean[i] * a.cos())
        });
        assert!((f64::atan2(s, c) - 3.1).abs() > 1.0);
    }

    #[test]
    fn wrap_angle_lands_in_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn non_positive_definite_covariance_is_an_error_not_a_nan() {
        let g = Gaussian {
            mean: DVector::from_vec(vec![0.0, 0.0]),
            covariance: DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]),
        };
        let w = UkfParameters::default().weights(2);
        let q = DVector::zeros(2);
        assert_eq!(
            predict(&g, &w, &[false, false], &q, |_| {}),
            Err(StepError::NotPositiveDefinite)
        );
    }
}
