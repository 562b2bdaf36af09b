//! Labelled sequence sets and pure readers for the UCR/UEA `.ts` format and MediaPipe
//! `point_history.csv`.
//!
//! ```text
//!  "@problemName X\n@dimensions 2\n…@data\n1,2,3:4,5,6:A\n"  ──parse_ts──►  Dataset
//!  "3,0,0,0.01,-0.02,…" (label + 16 (x, y))          ──parse_point_history──► Dataset
//!  Dataset ──stratified_split(fraction, seed)──► (train, test)        deterministic
//! ```

use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{MotionError, Result};

/// Most series a reader accepts.
pub const MAX_SERIES: usize = 1_000_000;
/// Most frames per series a reader accepts.
pub const MAX_LENGTH: usize = 100_000;
/// Most dimensions per series a reader accepts.
pub const MAX_DIMENSIONS: usize = 1_000;
/// Most classes a reader accepts.
pub const MAX_CLASSES: usize = 10_000;
/// Largest magnitude of a value the readers and [`Dataset::check`] accept: the models sum
/// squares of values and of their steps over a whole data set, which must stay finite (from
/// about 1e153 the HMMs' variances overflowed and training failed with a message about
/// parameters or missing values).
pub const MAX_ABS_VALUE: f64 = 1e100;

/// Labelled multivariate sequences: `series[i]` has rows = frames and columns = dimensions.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// The sequences.
    pub series: Vec<DMatrix<f64>>,
    /// Class index of each sequence, into `class_names`.
    pub labels: Vec<usize>,
    /// Class names.
    pub class_names: Vec<String>,
}

impl Dataset {
    /// Number of sequences.
    pub fn len(&self) -> usize {
        self.series.len()
    }
    /// Whether there are no sequences.
    pub fn is_empty(&self) -> bool {
        self.series.is_empty()
    }
    /// Dimension of the sequences (0 when empty).
    pub fn dim(&self) -> usize {
        self.series.first().map_or(0, |s| s.ncols())
    }

    /// Checks labels, class names and that all sequences share one dimension and are finite.
    pub fn check(&self) -> Result<()> {
        if self.series.len() != self.labels.len() {
            return Err(MotionError::InvalidData(
                "one label per sequence expected".into(),
            ));
        }
        let dim = self.dim();
        for (i, (s, &l)) in self.series.iter().zip(&self.labels).enumerate() {
            if s.nrows() == 0 || s.ncols() != dim {
                return Err(MotionError::InvalidData(format!(
                    "sequence {i} is empty or has a different dimension"
                )));
            }
            if s.iter().any(|v| !v.is_finite()) {
                return Err(MotionError::InvalidData(format!(
                    "sequence {i} holds a missing or non-finite value"
                )));
            }
            if s.iter().any(|v| v.abs() > MAX_ABS_VALUE) {
                return Err(MotionError::Limit(format!(
                    "sequence {i} holds a value beyond ±{MAX_ABS_VALUE:e}"
                )));
            }
            if l >= self.class_names.len() {
                return Err(MotionError::InvalidData(format!(
                    "sequence {i} has label {l} without a class name"
                )));
            }
        }
        Ok(())
    }

    /// Replaces missing values (NaN) by linear interpolation within each dimension of each
    /// sequence; leading and trailing gaps take the nearest value; an all-missing dimension
    /// becomes 0.
    pub fn impute_missing(&mut self) {
        for s in &mut self.series {
            for d in 0..s.ncols() {
                let known: Vec<usize> = (0..s.nrows()).filter(|&t| s[(t, d)].is_finite()).collect();
                if known.is_empty() {
                    for t in 0..s.nrows() {
                        s[(t, d)] = 0.0;
                    }
                    continue;
                }
                for t in 0..s.nrows() {
                    if s[(t, d)].is_finite() {
                        continue;
                    }
                    let after = known.partition_point(|&k| k < t);
                    s[(t, d)] = match (after.checked_sub(1).map(|i| known[i]), known.get(after)) {
                        (Some(a), Some(&b)) => {
                            let w = (t - a) as f64 / (b - a) as f64;
                            s[(a, d)] * (1.0 - w) + s[(b, d)] * w
                        }
                        (Some(a), None) => s[(a, d)],
                        (None, Some(&b)) => s[(b, d)],
                        (None, None) => 0.0,
                    };
                }
            }
        }
    }

    /// The subset at `idx` (same class names).
    pub fn subset(&self, idx: &[usize]) -> Dataset {
        Dataset {
            series: idx.iter().map(|&i| self.series[i].clone()).collect(),
            labels: idx.iter().map(|&i| self.labels[i]).collect(),
            class_names: self.class_names.clone(),
        }
    }

    /// Deterministic stratified split: within each class, a seeded shuffle puts
    /// `round(test_fraction · n_class)` sequences in the test set. Returns (train, test).
    pub fn stratified_split(&self, test_fraction: f64, seed: u64) -> Result<(Dataset, Dataset)> {
        if !(test_fraction.is_finite() && (0.0..1.0).contains(&test_fraction)) {
            return Err(MotionError::InvalidParam(
                "test_fraction must be in [0, 1)".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut train, mut test) = (Vec::new(), Vec::new());
        for c in 0..self.class_names.len() {
            let mut idx: Vec<usize> = (0..self.len()).filter(|&i| self.labels[i] == c).collect();
            // Fisher-Yates with the seeded generator.
            for i in (1..idx.len()).rev() {
                let j = rng.random_range(0..=i);
                idx.swap(i, j);
            }
            let n_test = (test_fraction * idx.len() as f64).round() as usize;
            test.extend_from_slice(&idx[..n_test]);
            train.extend_from_slice(&idx[n_test..]);
        }
        train.sort_unstable();
        test.sort_unstable();
        Ok((self.subset(&train), self.subset(&test)))
    }
}

impl Dataset {
    /// Deterministic blocked split for data recorded as overlapping sliding windows (such as
    /// `point_history.csv`, where a row is mostly the previous row shifted by one frame): within
    /// each class, in file order, the last `round(test_fraction · n_class)` sequences form the
    /// test set and the `guard` sequences just before them are dropped, so no test window shares
    /// frames with a training window. A random split of such data puts near-copies of each test
    /// window in the training set. Returns (train, test).
    pub fn blocked_split(&self, test_fraction: f64, guard: usize) -> Result<(Dataset, Dataset)> {
        if !(test_fraction.is_finite() && (0.0..1.0).contains(&test_fraction)) {
            return Err(MotionError::InvalidParam(
                "test_fraction must be in [0, 1)".into(),
            ));
        }
        let (mut train, mut test) = (Vec::new(), Vec::new());
        for c in 0..self.class_names.len() {
            let idx: Vec<usize> = (0..self.len()).filter(|&i| self.labels[i] == c).collect();
            let n_test = (test_fraction * idx.len() as f64).round() as usize;
            let cut = idx.len() - n_test;
            if !idx.is_empty() && cut <= guard {
                return Err(MotionError::InvalidData(format!(
                    "class '{}' has {} sequences: too few for a test fraction of {test_fraction} and a guard of {guard}",
                    self.class_names[c],
                    idx.len()
                )));
            }
            test.extend_from_slice(&idx[cut..]);
            train.extend_from_slice(&idx[..cut.saturating_sub(guard)]);
        }
        train.sort_unstable();
        test.sort_unstable();
        Ok((self.subset(&train), self.subset(&test)))
    }
}

fn perr(line: usize, msg: impl Into<String>) -> MotionError {
    MotionError::Parse {
        line,
        msg: msg.into(),
    }
}

fn parse_value(tok: &str, line: usize) -> Result<f64> {
    let tok = tok.trim();
    if tok == "?" || tok.eq_ignore_ascii_case("nan") {
        return Ok(f64::NAN);
    }
    let v: f64 = tok
        .parse()
        .map_err(|_| perr(line, format!("'{tok}' is not a number")))?;
    if !v.is_finite() {
        return Err(perr(line, format!("'{tok}' is not finite")));
    }
    if v.abs() > MAX_ABS_VALUE {
        return Err(perr(line, format!("{v:e} is beyond ±{MAX_ABS_VALUE:e}")));
    }
    Ok(v)
}

/// Parses a UCR/UEA `.ts` file (as written by aeon/sktime): `#` comments, the header tags
/// `@problemName`, `@timeStamps`, `@missing`, `@univariate`, `@dimensions`, `@equalLength`,
/// `@seriesLength`, `@classLabel`, then `@data` lines with dimensions separated by `:` and values
/// by `,`, the class label last. Unequal lengths across cases are kept; `?` marks a missing
/// value (NaN, see [`Dataset::impute_missing`]). Class indices follow the `@classLabel` list
/// when it is given, else the order of first appearance. Files with `@timeStamps true` or
/// without class labels are rejected (the readers serve classification).
pub fn parse_ts(text: &str) -> Result<Dataset> {
    let mut in_data = false;
    let mut declared: Option<Vec<String>> = None;
    let mut has_labels = None;
    let mut dims_decl: Option<usize> = None;
    let mut ds = Dataset::default();
    for (i, raw) in text.lines().enumerate() {
        let ln = i + 1;
        let line = raw.trim().trim_start_matches('\u{feff}');
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if !in_data {
            if !line.starts_with('@') {
                return Err(perr(
                    ln,
                    "expected a header tag starting with '@' before @data",
                ));
            }
            let mut parts = line.split_whitespace();
            let tag = parts.next().unwrap_or("").to_ascii_lowercase();
            let rest: Vec<&str> = parts.collect();
            let flag = |rest: &[&str]| -> Result<bool> {
                match rest.first().map(|s| s.to_ascii_lowercase()) {
                    Some(s) if s == "true" => Ok(true),
                    Some(s) if s == "false" => Ok(false),
                    _ => Err(perr(ln, format!("{tag} needs true or false"))),
                }
            };
            match tag.as_str() {
                "@problemname" | "@missing" | "@univariate" | "@equallength" | "@serieslength"
                | "@targetlabel" => {
                    if tag == "@targetlabel" && flag(&rest)? {
                        return Err(perr(
                            ln,
                            "regression .ts files (@targetLabel true) are not supported",
                        ));
                    }
                }
                "@timestamps" => {
                    if flag(&rest)? {
                        return Err(perr(ln, "@timeStamps true is not supported"));
                    }
                }
                "@dimensions" => {
                    let d: usize = rest
                        .first()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| perr(ln, "@dimensions needs a number"))?;
                    if d == 0 || d > MAX_DIMENSIONS {
                        return Err(perr(
                            ln,
                            format!("@dimensions must be in 1..={MAX_DIMENSIONS}"),
                        ));
                    }
                    dims_decl = Some(d);
                }
                "@classlabel" => {
                    let on = flag(&rest)?;
                    has_labels = Some(on);
                    if on && rest.len() > 1 {
                        if rest.len() - 1 > MAX_CLASSES {
                            return Err(MotionError::Limit(format!(
                                "more than {MAX_CLASSES} classes"
                            )));
                        }
                        let names: Vec<String> = rest[1..].iter().map(|s| s.to_string()).collect();
                        // a repeat left a class no case could have: training then said
                        // "class 'a' has no training sequence"
                        if let Some((_, n)) = names
                            .iter()
                            .enumerate()
                            .find(|(i, n)| names[..*i].contains(n))
                        {
                            return Err(perr(ln, format!("class label '{n}' is declared twice")));
                        }
                        declared = Some(names);
                    }
                }
                "@data" => {
                    if has_labels != Some(true) {
                        return Err(perr(ln, "@classLabel true is required before @data"));
                    }
                    if let Some(d) = &declared {
                        ds.class_names = d.clone();
                    }
                    in_data = true;
                }
                _ => return Err(perr(ln, format!("unknown header tag {tag}"))),
            }
            continue;
        }
        // A data case.
        let fields: Vec<&str> = line.split(':').collect();
        if fields.len() < 2 {
            return Err(perr(
                ln,
                "a case needs at least one dimension and a class label separated by ':'",
            ));
        }
        let label = fields[fields.len() - 1].trim();
        let dim_fields = &fields[..fields.len() - 1];
        if let Some(d) = dims_decl
            && dim_fields.len() != d
        {
            return Err(perr(
                ln,
                format!("case has {} dimensions, header says {d}", dim_fields.len()),
            ));
        }
        if dim_fields.len() > MAX_DIMENSIONS {
            return Err(MotionError::Limit(format!(
                "more than {MAX_DIMENSIONS} dimensions"
            )));
        }
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(dim_fields.len());
        for f in dim_fields {
            let vals: Vec<f64> = f
                .split(',')
                .map(|t| parse_value(t, ln))
                .collect::<Result<_>>()?;
            if vals.len() > MAX_LENGTH {
                return Err(MotionError::Limit(format!(
                    "series longer than {MAX_LENGTH}"
                )));
            }
            cols.push(vals);
        }
        let len = cols[0].len();
        if cols.iter().any(|c| c.len() != len) {
            return Err(perr(ln, "dimensions of one case have different lengths"));
        }
        let class = match ds.class_names.iter().position(|c| c == label) {
            Some(c) => c,
            None if declared.is_none() => {
                if ds.class_names.len() >= MAX_CLASSES {
                    return Err(MotionError::Limit(format!(
                        "more than {MAX_CLASSES} classes"
                    )));
                }
                ds.class_names.push(label.to_string());
                ds.class_names.len() - 1
            }
            None => {
                return Err(perr(
                    ln,
                    format!("class label '{label}' is not in @classLabel"),
                ));
            }
        };
        if ds.series.len() >= MAX_SERIES {
            return Err(MotionError::Limit(format!("more than {MAX_SERIES} series")));
        }
        let d = cols.len();
        ds.series.push(DMatrix::from_fn(len, d, |t, k| cols[k][t]));
        ds.labels.push(class);
    }
    if !in_data {
        return Err(perr(text.lines().count().max(1), "no @data section"));
    }
    if ds.series.is_empty() {
        return Err(perr(text.lines().count().max(1), "no cases after @data"));
    }
    let dim = ds.dim();
    if ds.series.iter().any(|s| s.ncols() != dim) {
        return Err(MotionError::InvalidData(
            "cases have different numbers of dimensions".into(),
        ));
    }
    Ok(ds)
}

/// Parses a class-name file, one name a line (as `point_history_labels.csv`; a byte-order mark
/// and blank lines are ignored).
pub fn parse_labels(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| l.trim().trim_start_matches('\u{feff}').trim().to_string())
        .filter(|l| !l.is_empty())
        .collect()
}

/// Parses MediaPipe `point_history.csv`: per line an integer label then 16 (x, y) fingertip
/// points (33 numbers) giving a 16 × 2 sequence. `class_names` names the labels (see
/// [`parse_labels`]); when empty the names are the label numbers `0..=max`.
pub fn parse_point_history(text: &str, class_names: &[String]) -> Result<Dataset> {
    let mut ds = Dataset::default();
    let mut max_label = 0usize;
    for (i, raw) in text.lines().enumerate() {
        let ln = i + 1;
        let line = raw.trim().trim_start_matches('\u{feff}');
        if line.is_empty() {
            continue;
        }
        let toks: Vec<&str> = line.split(',').collect();
        if toks.len() != 33 {
            return Err(perr(
                ln,
                format!(
                    "expected a label and 32 values, found {} fields",
                    toks.len()
                ),
            ));
        }
        let label: usize = toks[0]
            .trim()
            .parse()
            .map_err(|_| perr(ln, format!("label '{}' is not a class number", toks[0])))?;
        if label >= MAX_CLASSES {
            return Err(MotionError::Limit(format!("label above {MAX_CLASSES}")));
        }
        let mut vals = [0.0f64; 32];
        for (v, t) in vals.iter_mut().zip(&toks[1..]) {
            *v = parse_value(t, ln)?;
            if v.is_nan() {
                return Err(perr(ln, "missing value in point history"));
            }
        }
        if ds.series.len() >= MAX_SERIES {
            return Err(MotionError::Limit(format!("more than {MAX_SERIES} series")));
        }
        ds.series
            .push(DMatrix::from_fn(16, 2, |t, d| vals[2 * t + d]));
        ds.labels.push(label);
        max_label = max_label.max(label);
    }
    if ds.series.is_empty() {
        return Err(perr(1, "no point-history rows"));
    }
    if class_names.is_empty() {
        ds.class_names = (0..=max_label).map(|l| l.to_string()).collect();
    } else {
        if max_label >= class_names.len() {
            return Err(MotionError::InvalidData(format!(
                "label {max_label} has no class name ({} names given)",
                class_names.len()
            )));
        }
        ds.class_names = class_names.to_vec();
    }
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: &str = "# comment\n@problemName Toy\n@timeStamps false\n@missing true\n@univariate false\n@dimensions 2\n\
@equalLength false\n@classLabel true up down\n@data\n1,2,3:4,5,6:up\n3,2:?,1:down\n1,?,3,4:0,0,0,0:up\n";

    #[test]
    fn ts_multivariate_unequal_with_missing() {
        let mut ds = parse_ts(TS).unwrap();
        assert_eq!(ds.class_names, vec!["up", "down"]);
        assert_eq!(ds.labels, vec![0, 1, 0]);
        assert_eq!(ds.series[0].shape(), (3, 2));
        assert_eq!(ds.series[0][(2, 1)], 6.0);
        assert_eq!(ds.series[2].shape(), (4, 2));
        assert!(ds.series[1][(0, 1)].is_nan());
        assert!(ds.check().is_err());
        ds.impute_missing();
        ds.check().unwrap();
        assert_eq!(ds.series[1][(0, 1)], 1.0);
        assert_eq!(ds.series[2][(1, 0)], 2.0);
    }

    #[test]
    fn ts_univariate_without_declared_names() {
        let ds = parse_ts(
            "@problemName U\n@univariate true\n@classLabel true\n@data\n1.5,2,3:b\n0,0,0:a\n",
        )
        .unwrap();
        assert_eq!(ds.class_names, vec!["b", "a"]);
        assert_eq!(ds.series[0].shape(), (3, 1));
    }

    #[test]
    fn ts_errors_name_the_line() {
        let e = parse_ts("@problemName U\n@classLabel true a\n@data\n1,x,3:a\n").unwrap_err();
        assert_eq!(
            e,
            MotionError::Parse {
                line: 4,
                msg: "'x' is not a number".into()
            }
        );
        assert!(parse_ts("@classLabel true a\n@data\n1,2:b\n").is_err());
        assert!(parse_ts("@dimensions 2\n@classLabel true a\n@data\n1,2:a\n").is_err());
        assert!(parse_ts("@timeStamps true\n@classLabel true a\n@data\n").is_err());
        assert!(parse_ts("@classLabel true a\n").is_err());
        assert!(parse_ts("").is_err());
        assert!(parse_ts("@classLabel true a\n@data\n1,2:3,4,5:a\n").is_err());
        assert_eq!(
            parse_ts("@classLabel true a b a\n@data\n1,2:a\n").unwrap_err(),
            MotionError::Parse {
                line: 1,
                msg: "class label 'a' is declared twice".into()
            }
        );
    }

    #[test]
    fn point_history_rows() {
        let mut row = String::from("2");
        for k in 0..32 {
            row.push_str(&format!(",{}", k as f64 * 0.01));
        }
        let text = format!("{row}\n{}\n", row.replacen('2', "0", 1));
        let names = parse_labels("\u{feff}Stop\nClockwise\nCounter Clockwise\nMove\n");
        assert_eq!(names[0], "Stop");
        let ds = parse_point_history(&text, &names).unwrap();
        assert_eq!(ds.labels, vec![2, 0]);
        assert_eq!(ds.series[0].shape(), (16, 2));
        assert!((ds.series[0][(15, 1)] - 0.31).abs() < 1e-12);
        assert!(parse_point_history("1,2,3\n", &names).is_err());
        assert!(parse_point_history(&text.replacen('2', "9", 1), &names).is_err());
        assert_eq!(
            parse_point_history(&text, &[]).unwrap().class_names.len(),
            3
        );
    }

    #[test]
    fn values_too_large_to_train_on_are_refused_at_their_line() {
        // 1e160 overflowed the HMMs' features: "holds a non-finite value (impute missing
        // values first)", though no value was missing
        let mut row = String::from("1");
        for k in 0..32 {
            row.push_str(&format!(",{}", k as f64 * 0.01));
        }
        let text = format!("{row}\n{}\n", row.replacen(",0.01,", ",1e160,", 1));
        assert_eq!(
            parse_point_history(&text, &[]).unwrap_err(),
            MotionError::Parse {
                line: 2,
                msg: "1e160 is beyond ±1e100".into()
            }
        );
        assert!(parse_point_history(&text.replace("1e160", "-1e100"), &[]).is_ok());
        let e = parse_ts("@classLabel true a\n@data\n1,2:a\n1,-2e153:a\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "parse error at line 4: -2e153 is beyond ±1e100"
        );
        let mut ds = parse_ts("@classLabel true a\n@data\n1,2:a\n").unwrap();
        ds.series[0][(1, 0)] = 1e153;
        assert!(matches!(ds.check(), Err(MotionError::Limit(_))));
    }

    #[test]
    fn split_is_stratified_and_deterministic() {
        let ds = Dataset {
            series: (0..40)
                .map(|i| DMatrix::from_element(3, 1, i as f64))
                .collect(),
            labels: (0..40).map(|i| i % 2).collect(),
            class_names: vec!["a".into(), "b".into()],
        };
        let (tr, te) = ds.stratified_split(0.25, 3).unwrap();
        assert_eq!((tr.len(), te.len()), (30, 10));
        assert_eq!(te.labels.iter().filter(|&&l| l == 0).count(), 5);
        assert_eq!(ds.stratified_split(0.25, 3).unwrap().1, te);
        assert_ne!(ds.stratified_split(0.25, 4).unwrap().1, te);
        let (tr, te) = ds.blocked_split(0.25, 2).unwrap();
        assert_eq!((tr.len(), te.len()), (26, 10));
        // Class 0 is rows 0, 2, .., 38: test = its last 5 (rows 30..=38), guard drops 26 and 28.
        assert_eq!(te.series[0][(0, 0)], 30.0);
        assert!(
            tr.series
                .iter()
                .all(|s| s[(0, 0)] != 26.0 && s[(0, 0)] != 28.0)
        );
    }
}
