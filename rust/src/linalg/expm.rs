//! Matrix exponential by Padé(13) scaling and squaring (Higham, SIAM J. Matrix Anal. Appl. 26(4),
//! 2005, Algorithm 2.3 without the lower-degree shortcuts: the matrices here are small).

use super::ensure_square;
use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::DMatrix;

const PADE13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];
/// Largest 1-norm for which Padé(13) is accurate to unit round-off (Higham 2005, Table 2.3).
const THETA13: f64 = 5.371920351148152;

fn one_norm(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// e^M for a square, finite matrix M.
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    ensure_square("a", m)?;
    ensure_finite("a", m.iter())?;
    let n = m.nrows();
    if n == 0 {
        return Ok(DMatrix::zeros(0, 0));
    }
    let norm = one_norm(m);
    let squarings = if norm > THETA13 {
        (norm / THETA13).log2().ceil() as i32
    } else {
        0
    };
    let a = m / 2f64.powi(squarings);
    let id = DMatrix::<f64>::identity(n, n);
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let b = &PADE13;
    let u_inner = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9]);
    let u = &a * (u_inner + &a6 * b[7] + &a4 * b[5] + &a2 * b[3] + &id * b[1]);
    let v_inner = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8]);
    let v = v_inner + &a6 * b[6] + &a4 * b[4] + &a2 * b[2] + &id * b[0];
    let numerator = &v + &u;
    let denominator = &v - &u;
    let mut r = denominator
        .lu()
        .solve(&numerator)
        .ok_or_else(|| HdmpcError::invalid("a", "a matrix whose Padé denominator is invertible"))?;
    for _ in 0..squarings {
        r = &r * &r;
    }
    if r.iter().all(|v| v.is_finite()) {
        Ok(r)
    } else {
        Err(HdmpcError::invalid(
            "a",
            "a matrix whose exponential is finite in f64",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(m: &DMatrix<f64>, terms: usize) -> DMatrix<f64> {
        let n = m.nrows();
        let mut sum = DMatrix::identity(n, n);
        let mut term = DMatrix::identity(n, n);
        for k in 1..terms {
            term = &term * m / k as f64;
            sum += &term;
        }
        sum
    }

    #[test]
    fn matches_taylor_series_on_small_norm() {
        let m = DMatrix::from_row_slice(3, 3, &[0.1, -0.3, 0.2, 0.05, -0.4, 0.0, 0.3, 0.1, -0.2]);
        let diff = expm(&m).unwrap() - series(&m, 40);
        assert!(diff.amax() < 1e-14, "{diff}");
    }

    #[test]
    fn rotation_generator_gives_rotation_after_squaring() {
        let t = 20.0;
        let m = DMatrix::from_row_slice(2, 2, &[0.0, -t, t, 0.0]);
        let e = expm(&m).unwrap();
        let expected = DMatrix::from_row_slice(2, 2, &[t.cos(), -t.sin(), t.sin(), t.cos()]);
        assert!((e - expected).amax() < 1e-11);
    }

    #[test]
    fn rejects_non_square_and_nan() {
        assert!(matches!(
            expm(&DMatrix::zeros(2, 3)),
            Err(HdmpcError::Dimension { arg: "a", .. })
        ));
        let mut m = DMatrix::zeros(2, 2);
        m[(0, 1)] = f64::NAN;
        assert_eq!(expm(&m), Err(HdmpcError::NonFinite { arg: "a" }));
    }
}
