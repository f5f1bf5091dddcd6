//! Case names: the default name of a case from how its R is chosen, and the file-system-safe form
//! ([`slug`]) that names its output folder and files (so two cases must differ in it).

use super::RChoice;
use pliant_model::SampledProfile;

/// A file-system-safe name for a case or controller (`R=1` -> `R1`, `d=0.17` -> `d0_17`).
pub fn slug(name: &str) -> String {
    let mut s: String = name
        .chars()
        .filter_map(|c| match c {
            c if c.is_ascii_alphanumeric() || c == '-' => Some(c),
            '.' | ' ' | '_' | '<' => Some('_'),
            _ => None,
        })
        .collect();
    if s.is_empty() {
        s.push_str("case");
    }
    // Names are at most 64 characters (validated); a slug never grows past that.
    s.truncate(super::MAX_NAME_CHARS);
    s
}

pub(super) fn case_name(given: Option<&str>, r: RChoice, _stiffness: Option<&Vec<SampledProfile>>) -> String {
    match (given, r) {
        (Some(name), _) => name.to_string(),
        (None, RChoice::Fixed(r)) => format!("R={r}"),
        (None, RChoice::Budget { nm_per_rad, .. }) => format!("delta<={nm_per_rad}"),
    }
}
