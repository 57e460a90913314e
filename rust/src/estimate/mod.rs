//! Steady-state Kalman filter (predictor–corrector form), the estimator of the offset-free
//! controllers once their model is augmented with disturbance states.

use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use crate::linalg::{dare, ensure_shape, ensure_square};
use crate::model::pseudo_inverse;
use nalgebra::{DMatrix, DVector};

#[derive(Clone, Debug)]
pub struct SteadyStateKalman {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    /// Filter gain: x̂(k|k) = x̂(k|k−1) + L (y − C x̂(k|k−1)).
    gain: DMatrix<f64>,
    prior: DVector<f64>,
    posterior: DVector<f64>,
    /// C⁺: until a prior is given, the first measurement starts the filter at the minimum-norm
    /// state that explains it (disturbance states 0), instead of at an arbitrary zero.
    c_pinv: DMatrix<f64>,
    awaiting_first: bool,
}

impl SteadyStateKalman {
    /// Gain from the stationary prior covariance, DARE(Aᵀ, Cᵀ, W, V); W and V are the process and
    /// measurement noise covariances. Fails with a clear error if (C, A) is not detectable.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        w: &DMatrix<f64>,
        v: &DMatrix<f64>,
    ) -> Result<Self> {
        ensure_square("a", &a)?;
        let nx = a.nrows();
        ensure_shape("b", &b, nx, b.ncols())?;
        ensure_shape("c", &c, c.nrows(), nx)?;
        ensure_finite("b", b.iter())?;
        ensure_finite("c", c.iter())?;
        let prior_cov = dare(&a.transpose(), &c.transpose(), w, v).map_err(dual_names)?;
        let innovation_cov = &c * &prior_cov * c.transpose() + v;
        let gain = innovation_cov
            .lu()
            .solve(&(&c * &prior_cov))
            .map(|g| g.transpose())
            .ok_or_else(|| {
                HdmpcError::invalid("v", "a positive definite measurement covariance")
            })?;
        Ok(Self {
            prior: DVector::zeros(nx),
            posterior: DVector::zeros(nx),
            c_pinv: pseudo_inverse(&c)?,
            awaiting_first: true,
            a,
            b,
            c,
            gain,
        })
    }

    /// Filter for x⁺ = A x + B u + B_d d, d⁺ = d, y = C x + C_d d (n_d = columns of B_d; none
    /// for n_d = 0). The model is the caller's choice (`hdmpc.disturbance` picks one that is
    /// detectable, Pannocchia & Rawlings, AIChE J. 49(2), 2003); the four-tank's is B_d = I,
    /// C_d = 0 (Maeder & Morari, CDC 2007, with n_d = n_x). Variances: `state_noise` on x,
    /// `disturbance_noise` on d (random walk per sample), `measurement_noise` on y.
    pub fn offset_free(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        c: &DMatrix<f64>,
        b_d: &DMatrix<f64>,
        c_d: &DMatrix<f64>,
        noise: [f64; 3],
    ) -> Result<Self> {
        ensure_square("a", a)?;
        let [state_noise, disturbance_noise, measurement_noise] = noise;
        for (arg, v) in [
            ("state_noise", state_noise),
            ("disturbance_noise", disturbance_noise),
            ("measurement_noise", measurement_noise),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(HdmpcError::invalid(arg, "a finite variance > 0"));
            }
        }
        let nx = a.nrows();
        let nd = b_d.ncols();
        let (nu, ny) = (b.ncols(), c.nrows());
        ensure_shape("b", b, nx, nu)?;
        ensure_shape("c", c, ny, nx)?;
        ensure_shape("b_d", b_d, nx, nd)?;
        ensure_shape("c_d", c_d, ny, nd)?;
        ensure_finite("b_d", b_d.iter())?;
        ensure_finite("c_d", c_d.iter())?;
        let mut aa = DMatrix::identity(nx + nd, nx + nd);
        aa.view_mut((0, 0), (nx, nx)).copy_from(a);
        aa.view_mut((0, nx), (nx, nd)).copy_from(b_d);
        let mut ba = DMatrix::zeros(nx + nd, nu);
        ba.view_mut((0, 0), (nx, nu)).copy_from(b);
        let mut ca = DMatrix::zeros(ny, nx + nd);
        ca.view_mut((0, 0), (ny, nx)).copy_from(c);
        ca.view_mut((0, nx), (ny, nd)).copy_from(c_d);
        let w = DMatrix::from_diagonal(&DVector::from_iterator(
            nx + nd,
            (0..nx + nd).map(|i| {
                if i < nx {
                    state_noise
                } else {
                    disturbance_noise
                }
            }),
        ));
        let v = DMatrix::identity(ny, ny) * measurement_noise;
        Self::new(aa, ba, ca, &w, &v)
    }

    pub fn n_states(&self) -> usize {
        self.prior.len()
    }

    pub fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }

    /// Sets the prior estimate x̂(0|−1).
    pub fn reset(&mut self, prior: &[f64]) -> Result<()> {
        ensure_vector("x0", prior, self.prior.len())?;
        self.prior.copy_from_slice(prior);
        self.posterior.copy_from(&self.prior);
        self.awaiting_first = false;
        Ok(())
    }

    /// Forgets the estimate: the next measurement starts the filter again.
    pub fn restart(&mut self) {
        self.awaiting_first = true;
    }

    /// Measurement update with y; returns x̂(k|k).
    pub fn correct(&mut self, y: &[f64]) -> Result<&[f64]> {
        ensure_vector("y", y, self.c.nrows())?;
        if self.awaiting_first {
            self.prior = &self.c_pinv * DVector::from_column_slice(y);
            self.awaiting_first = false;
        }
        let innovation = DVector::from_column_slice(y) - &self.c * &self.prior;
        self.posterior = &self.prior + &self.gain * innovation;
        Ok(self.posterior.as_slice())
    }

    /// Time update with the applied input: x̂(k+1|k) = A x̂(k|k) + B u.
    pub fn predict(&mut self, u: &[f64]) -> Result<()> {
        ensure_vector("u", u, self.b.ncols())?;
        self.prior = &self.a * &self.posterior + &self.b * DVector::from_column_slice(u);
        Ok(())
    }
}

/// The filter's DARE runs on the dual pair (Aᵀ, Cᵀ, W, V): errors must name the filter's
/// arguments, not the regulator's.
fn dual_names(e: HdmpcError) -> HdmpcError {
    let rename = |arg: &'static str| match arg {
        "a" => "a",
        "b" => "c",
        "q" => "w",
        "r" => "v",
        other => other,
    };
    match e {
        HdmpcError::NotStabilizable { .. } => HdmpcError::NotStabilizable {
            what: "(c, a): expected a detectable pair; a mode that does not decay is not seen in y"
                .into(),
        },
        HdmpcError::InvalidValue { arg, expected } => HdmpcError::InvalidValue {
            arg: rename(arg),
            expected,
        },
        HdmpcError::Dimension { arg, expected, got } => HdmpcError::Dimension {
            arg: rename(arg),
            expected,
            got,
        },
        HdmpcError::NonFinite { arg } => HdmpcError::NonFinite { arg: rename(arg) },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_constant_offset_of_integrating_disturbance() {
        // x⁺ = 0.9 x + u + d, d⁺ = d, y = x: the augmented filter must recover d = 0.5.
        let a = DMatrix::from_row_slice(2, 2, &[0.9, 1.0, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let w = DMatrix::from_diagonal(&DVector::from_vec(vec![1e-4, 1e-2]));
        let v = DMatrix::from_element(1, 1, 1e-4);
        let mut kf = SteadyStateKalman::new(a, b, c, &w, &v).unwrap();
        let (mut x, d) = (0.0, 0.5);
        for _ in 0..300 {
            let est = kf.correct(&[x]).unwrap().to_vec();
            let u = -0.2 * est[0];
            kf.predict(&[u]).unwrap();
            x = 0.9 * x + u + d;
        }
        let est = kf.correct(&[x]).unwrap();
        assert!((est[1] - d).abs() < 1e-6, "{est:?}");
    }

    #[test]
    fn an_output_disturbance_model_recovers_a_measurement_offset() {
        // Two states, the second unmeasured; y = x1 + d with d = 0.3 (B_d = 0, C_d = 1).
        let a = DMatrix::from_row_slice(2, 2, &[0.8, 0.1, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.5]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let (b_d, c_d) = (DMatrix::zeros(2, 1), DMatrix::from_element(1, 1, 1.0));
        let mut kf =
            SteadyStateKalman::offset_free(&a, &b, &c, &b_d, &c_d, [1e-6, 1e-4, 1e-4]).unwrap();
        assert_eq!(kf.n_states(), 3);
        let mut x = DVector::from_row_slice(&[0.2, -0.1]);
        for k in 0..400 {
            let u = [0.1 * (k % 7) as f64];
            kf.correct(&[x[0] + 0.3]).unwrap();
            kf.predict(&u).unwrap();
            x = &a * &x + &b * u[0];
        }
        let est = kf.correct(&[x[0] + 0.3]).unwrap();
        assert!((est[2] - 0.3).abs() < 1e-6, "{est:?}");
        assert!((est[1] - x[1]).abs() < 1e-6, "{est:?}");
    }

    #[test]
    fn refuses_undetectable_pair() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.5]);
        let c = DMatrix::from_row_slice(1, 2, &[0.0, 1.0]);
        let err = SteadyStateKalman::new(
            a,
            DMatrix::zeros(2, 1),
            c,
            &DMatrix::identity(2, 2),
            &DMatrix::identity(1, 1),
        )
        .unwrap_err();
        assert!(matches!(err, HdmpcError::NotStabilizable { .. }), "{err}");
    }
}
