//! Numbers in normalised tokens: digits and spoken forms.
//!
//! ```text
//!  "10" "2.5"                        digits
//!  "ten" "twenty five" "a hundred and twenty"          cardinals (up to thousands)
//!  "fifteen point five" "point seven five" "1 point 25"  decimals read digit by digit
//!  "two and a half" "one and a quarter" "three and three quarters"
//!  "half a" "a half" "a quarter of a" "three quarters of an"   fractions before a unit
//!  "a couple of" "a pair of" "a dozen" "a single"   idioms;  "a"/"an" before a unit = 1
//!  "minus five" "negative 5"                        signs (refused later as a distance)
//! ```
//!
//! Vague amounts ("a few", "a bit") are not numbers: the slot layer asks "how far?" instead of
//! guessing.

fn small(w: &str) -> Option<f64> {
    Some(match w {
        "zero" | "nought" | "naught" => 0.0,
        "one" => 1.0,
        "two" => 2.0,
        "three" => 3.0,
        "four" => 4.0,
        "five" => 5.0,
        "six" => 6.0,
        "seven" => 7.0,
        "eight" => 8.0,
        "nine" => 9.0,
        "ten" => 10.0,
        "eleven" => 11.0,
        "twelve" => 12.0,
        "thirteen" => 13.0,
        "fourteen" => 14.0,
        "fifteen" => 15.0,
        "sixteen" => 16.0,
        "seventeen" => 17.0,
        "eighteen" => 18.0,
        "nineteen" => 19.0,
        _ => return None,
    })
}

fn tens(w: &str) -> Option<f64> {
    Some(match w {
        "twenty" => 20.0,
        "thirty" => 30.0,
        "forty" | "fourty" => 40.0,
        "fifty" => 50.0,
        "sixty" => 60.0,
        "seventy" => 70.0,
        "eighty" => 80.0,
        "ninety" => 90.0,
        _ => return None,
    })
}

fn digit_word(w: &str) -> Option<char> {
    Some(match w {
        "zero" | "oh" | "o" | "nought" => '0',
        "one" => '1',
        "two" => '2',
        "three" => '3',
        "four" => '4',
        "five" => '5',
        "six" => '6',
        "seven" => '7',
        "eight" => '8',
        "nine" => '9',
        _ => return None,
    })
}

fn digits(w: &str) -> Option<f64> {
    if w.is_empty() || w.len() > 12 || !w.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
        return None;
    }
    if w.bytes().filter(|&b| b == b'.').count() > 1 {
        return None;
    }
    w.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// True if `w` is a number on its own: digits or a cardinal word.
pub(crate) fn is_number_word(w: &str) -> bool {
    digits(w).is_some() || small(w).is_some() || tens(w).is_some() || w == "hundred"
}

fn get(t: &[String], j: usize) -> &str {
    t.get(j).map_or("", String::as_str)
}

/// A number below one hundred in words, or a digit token.
fn below_100(t: &[String], j: usize) -> Option<(f64, usize)> {
    let w = get(t, j);
    if let Some(v) = digits(w) {
        return Some((v, 1));
    }
    if let Some(v) = tens(w) {
        if let Some(u) = small(get(t, j + 1)).filter(|u| (1.0..10.0).contains(u)) {
            return Some((v + u, 2));
        }
        return Some((v, 1));
    }
    small(w).map(|v| (v, 1))
}

/// An integer (or a digit token) in words, with hundreds and thousands.
fn cardinal(t: &[String], i: usize) -> Option<(f64, usize)> {
    let mut j = i;
    let mut total = 0.0;
    let mut cur;
    if get(t, j) == "a" && matches!(get(t, j + 1), "hundred" | "thousand") {
        cur = 1.0;
        j += 1;
    } else if get(t, j) == "hundred" {
        cur = 1.0;
    } else {
        let (v, n) = below_100(t, j)?;
        cur = v;
        j += n;
        if digits(get(t, i)).is_some() {
            return Some((v, n));
        }
    }
    loop {
        match get(t, j) {
            "hundred" => {
                cur *= 100.0;
                j += 1;
                let skip_and = usize::from(get(t, j) == "and" && below_100(t, j + 1).is_some());
                if let Some((v, n)) = below_100(t, j + skip_and)
                    && digits(get(t, j + skip_and)).is_none()
                {
                    cur += v;
                    j += skip_and + n;
                }
            }
            "thousand" => {
                total += cur * 1000.0;
                cur = 0.0;
                j += 1;
                let skip_and = usize::from(get(t, j) == "and" && below_100(t, j + 1).is_some());
                match below_100(t, j + skip_and) {
                    Some((v, n)) if digits(get(t, j + skip_and)).is_none() => {
                        cur = v;
                        j += skip_and + n;
                    }
                    _ => break,
                }
            }
            _ => break,
        }
    }
    Some((total + cur, j - i))
}

/// Fraction idioms that stand before a unit ("half a", "a quarter of an", "a couple of").
fn idiom(t: &[String], i: usize) -> Option<(f64, usize)> {
    let w0 = get(t, i);
    let w1 = get(t, i + 1);
    let w2 = get(t, i + 2);
    let w3 = get(t, i + 3);
    let art = |w: &str| matches!(w, "a" | "an");
    let frac = |w: &str| match w {
        "half" => Some(0.5),
        "quarter" => Some(0.25),
        "third" => Some(1.0 / 3.0),
        "fifth" => Some(0.2),
        "sixth" => Some(1.0 / 6.0),
        "eighth" => Some(0.125),
        "tenth" => Some(0.1),
        _ => None,
    };
    let three_quarters = w0 == "three" && matches!(w1, "quarters" | "quarter");
    // "a quarter of a", "an eighth of a", "one tenth of a", "three quarters of an"
    if (art(w0) || w0 == "one")
        && w1 != "half"
        && let Some(f) = frac(w1)
        && w2 == "of"
        && art(w3)
    {
        return Some((f, 4));
    }
    if three_quarters && w2 == "of" && art(w3) {
        return Some((0.75, 4));
    }
    if w0 != "half"
        && let Some(f) = frac(w0)
        && w1 == "of"
        && art(w2)
    {
        return Some((f, 3));
    }
    if w0 == "half" && w1 == "of" && art(w2) {
        return Some((0.5, 3));
    }
    if w0 == "half" && art(w1) {
        return Some((0.5, 2));
    }
    if art(w0)
        && let Some(f) = frac(w1)
    {
        return Some((f, 2));
    }
    if three_quarters {
        return Some((0.75, 2));
    }
    if let Some(f) = frac(w0) {
        return Some((f, 1));
    }
    if art(w0) && w1 == "couple" {
        return Some((2.0, if w2 == "of" { 3 } else { 2 }));
    }
    if w0 == "couple" && w1 == "of" {
        return Some((2.0, 2));
    }
    if art(w0) && w1 == "pair" && w2 == "of" {
        return Some((2.0, 3));
    }
    if art(w0) && w1 == "dozen" {
        return Some((12.0, 2));
    }
    if art(w0) && w1 == "single" {
        return Some((1.0, 2));
    }
    None
}

/// Parses a number starting at token `i`; returns the value and how many tokens it used.
///
/// Bare "a"/"an" is not a number here (the slot layer reads it as 1 only before a unit).
pub(crate) fn parse_number(t: &[String], i: usize) -> Option<(f64, usize)> {
    let (sign, start) = match get(t, i) {
        "minus" | "negative" => (-1.0, i + 1),
        _ => (1.0, i),
    };
    if let Some((v, n)) = idiom(t, start) {
        return Some((sign * v, start - i + n));
    }
    let mut j = start;
    let mut v;
    if get(t, j) == "point" {
        v = 0.0;
    } else {
        let (c, n) = cardinal(t, j)?;
        v = c;
        j += n;
    }
    // decimals: "point five", "point two five", "point 25"
    if get(t, j) == "point" {
        let mut s = String::from("0.");
        let mut k = j + 1;
        if let Some(d) = digits(get(t, k)).filter(|_| !get(t, k).contains('.')) {
            let _ = d;
            s.push_str(get(t, k));
            k += 1;
        } else {
            while let Some(c) = digit_word(get(t, k)) {
                s.push(c);
                k += 1;
                if s.len() > 8 {
                    break;
                }
            }
        }
        if k > j + 1 {
            if let Ok(f) = s.parse::<f64>() {
                v += f;
                j = k;
            }
        } else if j == start {
            return None;
        }
    }
    // "and a half", "and a quarter", "and three quarters"
    if get(t, j) == "and" {
        let add = match (get(t, j + 1), get(t, j + 2)) {
            ("a" | "an", "half") => Some((0.5, 3)),
            ("a" | "an", "quarter") => Some((0.25, 3)),
            ("three", "quarters") => Some((0.75, 3)),
            ("half", _) => Some((0.5, 2)),
            _ => None,
        };
        if let Some((a, n)) = add {
            v += a;
            j += n;
        }
    }
    Some((sign * v, j - i))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Option<(f64, usize)> {
        let t: Vec<String> = s.split_whitespace().map(str::to_string).collect();
        parse_number(&t, 0)
    }

    fn v(s: &str) -> f64 {
        p(s).unwrap_or_else(|| panic!("no number in {s:?}")).0
    }

    #[test]
    fn digits_and_words() {
        assert_eq!(v("10"), 10.0);
        assert_eq!(v("2.5"), 2.5);
        assert_eq!(v("ten"), 10.0);
        assert_eq!(v("twenty five"), 25.0);
        assert_eq!(v("ninety"), 90.0);
        assert_eq!(v("a hundred"), 100.0);
        assert_eq!(v("one hundred and twenty"), 120.0);
        assert_eq!(v("three hundred fifty"), 350.0);
        assert_eq!(v("two thousand"), 2000.0);
        assert_eq!(p("twenty five cm"), Some((25.0, 2)));
    }

    #[test]
    fn decimals_and_fractions() {
        assert_eq!(v("fifteen point five"), 15.5);
        assert_eq!(v("one point two five"), 1.25);
        assert_eq!(v("point five"), 0.5);
        assert_eq!(v("1 point 25"), 1.25);
        assert_eq!(v("two and a half"), 2.5);
        assert_eq!(v("2 and a half"), 2.5);
        assert_eq!(v("one and a quarter"), 1.25);
        assert_eq!(v("three and three quarters"), 3.75);
        assert_eq!(p("two and a half centimeter"), Some((2.5, 4)));
    }

    #[test]
    fn idioms() {
        assert_eq!(p("half a meter"), Some((0.5, 2)));
        assert_eq!(p("a half inch"), Some((0.5, 2)));
        assert_eq!(p("a quarter of an inch"), Some((0.25, 4)));
        assert_eq!(p("three quarters of a centimeter"), Some((0.75, 4)));
        assert_eq!(p("a couple of centimeter"), Some((2.0, 3)));
        assert_eq!(p("a couple cm"), Some((2.0, 2)));
        assert_eq!(p("a dozen mm"), Some((12.0, 2)));
        assert_eq!(p("quarter turn"), Some((0.25, 1)));
        assert_eq!(p("an eighth of a turn"), Some((0.125, 4)));
        assert_eq!(p("a tenth of a meter"), Some((0.1, 4)));
        assert_eq!(p("three quarter turn"), Some((0.75, 2)));
        assert_eq!(p("one eighth of an inch"), Some((0.125, 4)));
    }

    #[test]
    fn signs_and_non_numbers() {
        assert_eq!(v("minus five"), -5.0);
        assert_eq!(v("negative 5"), -5.0);
        assert_eq!(p("a few"), None);
        assert_eq!(p("a"), None);
        assert_eq!(p("point"), None);
        assert_eq!(p("left"), None);
        assert_eq!(p("1.2.3"), None);
        assert_eq!(p("and"), None);
        assert_eq!(p(""), None);
    }
}
