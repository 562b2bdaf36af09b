//! The 2-D variant on real MediaPipe hand poses (`keypoint.csv`: label, then 21 landmarks as
//! (x, y) relative to the wrist, scaled to [-1, 1]; labels 0 Open, 1 Close, 2 Pointer).
//!
//! ```text
//! csv text ─parse_keypoint_csv─> rows ─split_held_out─> train | test
//!   row ─keypoint_features─> 50 floats: points 1-20 in a 2-D hand frame (40), fingertip lengths (5),
//!                            joint angles (5) ─> LSTM with T = 1 (the poses are single frames)
//! ```
//!
//! MediaPipe's landmarks 1-20 are the paper's points 1-20; its point 0 is the wrist, so the palm
//! centre is taken as the midpoint of the wrist and the middle knuckle (9), as for WebXR. The 2-D
//! frame has y towards the middle knuckle and x perpendicular, signed so that the index knuckle is
//! on +x (left and right hands look alike). There is no time axis in these poses, so no angular
//! velocity and a window of one frame.

use crate::GestureError;
use crate::dataset::SequenceSet;
use crate::features::{lengths_and_angles, norm, sub};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Largest number of rows parsed.
pub const MAX_ROWS: usize = 1_000_000;
/// Largest label accepted.
pub const MAX_LABEL: u32 = 63;
/// Class names of `keypoint_labels.csv`.
pub const KEYPOINT_CLASSES: [&str; 3] = ["open", "close", "pointer"];
/// Features per pose.
pub const KEYPOINT_DIM: usize = 50;

/// One labelled pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointRow {
    /// Class label.
    pub label: u32,
    /// The 21 landmarks.
    pub points: [[f32; 2]; 21],
}

/// Parses `keypoint.csv` text (blank lines skipped; a UTF-8 BOM allowed).
pub fn parse_keypoint_csv(text: &str) -> Result<Vec<KeypointRow>, GestureError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut rows = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if rows.len() >= MAX_ROWS {
            return Err(GestureError::Data(format!("more than {MAX_ROWS} rows")));
        }
        let err = |m: String| GestureError::Data(format!("line {}: {m}", ln + 1));
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 43 {
            return Err(err(format!(
                "{} fields, expected 43 (label + 21 x (x, y))",
                fields.len()
            )));
        }
        let label: u32 = fields[0]
            .parse()
            .map_err(|_| err(format!("label `{}` is not an integer", fields[0])))?;
        if label > MAX_LABEL {
            return Err(err(format!("label {label} exceeds {MAX_LABEL}")));
        }
        let mut points = [[0f32; 2]; 21];
        for (k, f) in fields[1..].iter().enumerate() {
            let v: f32 = f
                .parse()
                .map_err(|_| err(format!("`{f}` is not a number")))?;
            if !v.is_finite() {
                return Err(err(format!("`{f}` is not finite")));
            }
            points[k / 2][k % 2] = v;
        }
        rows.push(KeypointRow { label, points });
    }
    Ok(rows)
}

/// The 50 features of one pose (see the module docs).
pub fn keypoint_features(points: &[[f32; 2]; 21]) -> Result<[f32; KEYPOINT_DIM], GestureError> {
    let palm = [
        0.5 * (points[0][0] + points[9][0]),
        0.5 * (points[0][1] + points[9][1]),
    ];
    let ay = sub(&points[9], &palm);
    let n = norm(&ay);
    if n < 1e-6 {
        return Err(GestureError::Data(
            "wrist and middle knuckle coincide".into(),
        ));
    }
    let y = [ay[0] / n, ay[1] / n];
    let mut x = [y[1], -y[0]];
    let kn = sub(&points[5], &points[17]);
    if kn[0] * x[0] + kn[1] * x[1] < 0.0 {
        x = [-x[0], -x[1]];
    }
    let mut local = [[0f32; 2]; 21];
    for (k, p) in points.iter().enumerate() {
        let a = sub(p, &palm);
        local[k] = [a[0] * x[0] + a[1] * x[1], a[0] * y[0] + a[1] * y[1]];
    }
    local[0] = [0.0, 0.0];
    let (lengths, angles) = lengths_and_angles(&local);
    let mut out = [0f32; KEYPOINT_DIM];
    for k in 0..20 {
        out[2 * k] = local[k + 1][0];
        out[2 * k + 1] = local[k + 1][1];
    }
    out[40..45].copy_from_slice(&lengths);
    out[45..50].copy_from_slice(&angles);
    Ok(out)
}

/// A held-out split that keeps neighbouring rows together: each class's rows, in file order, are
/// cut into `blocks` contiguous blocks and a seeded choice of `test_blocks` of them is held out
/// (consecutive rows of a recording are near duplicates, so a row-wise shuffle would leak).
/// Returns `(train, test)` row indices.
pub fn split_held_out(
    rows: &[KeypointRow],
    blocks: usize,
    test_blocks: usize,
    seed: u64,
) -> Result<(Vec<usize>, Vec<usize>), GestureError> {
    if blocks < 2 || test_blocks == 0 || test_blocks >= blocks || blocks > 1000 {
        return Err(GestureError::InvalidParam(
            "need 2 <= blocks <= 1000 and 0 < test_blocks < blocks".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut labels: Vec<u32> = rows.iter().map(|r| r.label).collect();
    labels.sort_unstable();
    labels.dedup();
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for label in labels {
        let idx: Vec<usize> = (0..rows.len())
            .filter(|&i| rows[i].label == label)
            .collect();
        let mut chosen: Vec<usize> = (0..blocks).collect();
        for i in (1..blocks).rev() {
            let j = rng.random_range(0..=i);
            chosen.swap(i, j);
        }
        let held = &chosen[..test_blocks];
        for (pos, &i) in idx.iter().enumerate() {
            let block = pos * blocks / idx.len();
            if held.contains(&block) {
                test.push(i);
            } else {
                train.push(i);
            }
        }
    }
    train.sort_unstable();
    test.sort_unstable();
    Ok((train, test))
}

/// One-frame windows of the given rows.
pub fn keypoint_set(rows: &[KeypointRow], which: &[usize]) -> Result<SequenceSet, GestureError> {
    let mut set = SequenceSet::new(1, KEYPOINT_DIM);
    for &i in which {
        let row = rows
            .get(i)
            .ok_or_else(|| GestureError::Data(format!("row {i} out of range")))?;
        let f = keypoint_features(&row.points)?;
        set.push(&f, row.label, 1.0, i as u32)?;
    }
    Ok(set)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A tiny synthetic keypoint.csv: open hands, fists and pointers, slightly jittered.
    pub(crate) fn synthetic_csv(per_class: usize, seed: u64) -> String {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = String::new();
        for i in 0..3 * per_class {
            let label = i % 3;
            let mut pts = vec![[0f32, 0.0]; 21];
            pts[1] = [0.2, -0.05];
            pts[2] = [0.35, -0.18];
            let open_thumb = label == 0;
            pts[3] = if open_thumb {
                [0.48, -0.3]
            } else {
                [0.3, -0.35]
            };
            pts[4] = if open_thumb {
                [0.6, -0.38]
            } else {
                [0.18, -0.4]
            };
            for f in 0..4 {
                let bx = 0.26 - 0.13 * f as f32;
                let mcp = [bx, -0.48];
                pts[5 + 4 * f] = mcp;
                let straight = label == 0 || (label == 2 && f == 0);
                for s in 1..4 {
                    pts[5 + 4 * f + s] = if straight {
                        [bx + 0.02 * s as f32, -0.48 - 0.16 * s as f32]
                    } else {
                        [bx - 0.02 * s as f32, -0.6 + 0.08 * s as f32 * s as f32]
                    };
                }
            }
            out.push_str(&label.to_string());
            for p in pts {
                for v in p {
                    out.push_str(&format!(",{}", v + rng.random_range(-0.02f32..0.02)));
                }
            }
            out.push('\n');
        }
        out
    }

    #[test]
    fn parses_rows_and_rejects_bad_ones() {
        let rows = parse_keypoint_csv(&format!("\u{feff}{}\n\n", synthetic_csv(2, 0))).unwrap();
        assert_eq!(rows.len(), 6);
        assert_eq!(rows[1].label, 1);
        assert!(parse_keypoint_csv("0,1,2").is_err());
        let mut bad = synthetic_csv(1, 0);
        bad = bad.replacen(",", ",x", 1);
        let e = parse_keypoint_csv(&bad).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        let nan = format!("0{}", ",NaN".repeat(42));
        assert!(parse_keypoint_csv(&nan).is_err());
    }

    #[test]
    fn features_are_rotation_and_mirror_invariant() {
        let rows = parse_keypoint_csv(&synthetic_csv(1, 1)).unwrap();
        let p = rows[0].points;
        let (s, c) = 0.7f32.sin_cos();
        let rotated = p.map(|[x, y]| [c * x - s * y, s * x + c * y]);
        let mirrored = p.map(|[x, y]| [-x, y]);
        let a = keypoint_features(&p).unwrap();
        for q in [rotated, mirrored] {
            let b = keypoint_features(&q).unwrap();
            for (u, v) in a.iter().zip(&b) {
                assert!((u - v).abs() < 1e-4);
            }
        }
        assert!(keypoint_features(&[[0.0; 2]; 21]).is_err());
    }

    #[test]
    fn split_is_disjoint_stratified_and_seeded() {
        let rows = parse_keypoint_csv(&synthetic_csv(20, 2)).unwrap();
        let (tr, te) = split_held_out(&rows, 10, 2, 4).unwrap();
        assert_eq!(tr.len() + te.len(), rows.len());
        assert!(tr.iter().all(|i| !te.contains(i)));
        for l in 0..3 {
            assert_eq!(te.iter().filter(|&&i| rows[i].label == l).count(), 4);
        }
        assert_eq!(split_held_out(&rows, 10, 2, 4).unwrap(), (tr, te));
        assert!(split_held_out(&rows, 3, 3, 0).is_err());
    }
}
