//! Bad input never panics: the readers return errors on arbitrary text.
use farhand_motion::{parse_labels, parse_point_history, parse_ts};
use proptest::prelude::*;

proptest! {
    #[test]
    fn ts_reader_survives_arbitrary_text(s in "(@[a-zA-Z]{0,12}( [a-z0-9?.]{0,6}){0,3}\n|[-0-9.,:?a-z]{0,40}\n|#[^\n]{0,10}\n){0,12}") {
        let _ = parse_ts(&s);
        let with_header = format!("@classLabel true a b\n@data\n{s}");
        let _ = parse_ts(&with_header);
    }

    #[test]
    fn point_history_reader_survives_arbitrary_text(s in "([-0-9.,e]{0,120}\n){0,6}") {
        let names = parse_labels("Stop\nMove\n");
        let _ = parse_point_history(&s, &names);
        let _ = parse_point_history(&s, &[]);
    }
}
