//! The text forms of quantities that flags and config fields share: sizes (`4GiB`) and
//! directions in degrees (`THETA,PHI`). One parser each, used by the command line, the build's
//! settings and the stages alike.

use crate::dir::Spherical;

/// Parses a size like `4GiB`, `512MB` or `1024` (bytes); `what` names the flag or field in
/// the message (`--memory-budget`, "field `build.memory_budget`").
pub fn parse_size(what: &str, text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let number: f64 = number
        .parse()
        .map_err(|_| format!("{what} '{text}': expected a size like 4GiB"))?;
    let scale = match unit.trim() {
        "" | "B" => 1.0,
        "KiB" => 1024.0,
        "MiB" => 1024.0 * 1024.0,
        "GiB" => 1024.0 * 1024.0 * 1024.0,
        "KB" | "kB" => 1e3,
        "MB" => 1e6,
        "GB" => 1e9,
        other => {
            return Err(format!(
                "{what} '{text}': unknown unit '{other}', expected B, KiB, MiB, GiB, KB, MB or GB"
            ));
        }
    };
    Ok((number * scale) as u64)
}

/// A size in bytes: read as [`parse_size`] reads it, printed in the largest binary unit
/// that divides it (`4GiB`, `26MiB`, `1000000`), so a default prints as a user writes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ByteSize(pub u64);

impl std::str::FromStr for ByteSize {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        parse_size("size", text).map(Self)
    }
}

impl std::fmt::Display for ByteSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0;
        for (unit, shift) in [("GiB", 30), ("MiB", 20), ("KiB", 10)] {
            if n > 0 && n.is_multiple_of(1 << shift) {
                return write!(f, "{}{unit}", n >> shift);
            }
        }
        write!(f, "{n}")
    }
}

/// Parses a direction `THETA,PHI` in degrees (theta in [0, 90]); `what` names the flag or
/// field in the message.
pub fn parse_direction(what: &str, text: &str) -> Result<Spherical, String> {
    let expected = || format!("{what} '{text}': expected THETA,PHI in degrees");
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| expected())?;
    let [theta, phi] = parts[..] else {
        return Err(expected());
    };
    if !(0.0..=90.0).contains(&theta) || !phi.is_finite() {
        return Err(format!(
            "{what} '{text}': theta must lie in [0, 90] degrees and phi be finite"
        ));
    }
    Ok(Spherical::from_degrees(theta, phi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_directions_parse_and_name_what_is_wrong() {
        assert_eq!(parse_size("x", "4GiB"), Ok(4 << 30));
        assert_eq!(parse_size("x", "1.5 MB"), Ok(1_500_000));
        assert!(
            parse_size("--memory-budget", "4XB")
                .unwrap_err()
                .contains("--memory-budget")
        );
        for text in ["4GiB", "26MiB", "64KiB", "1000000"] {
            assert_eq!(text.parse::<ByteSize>().unwrap().to_string(), text);
        }
        assert!(parse_direction("--view", "45,0").is_ok());
        assert!(
            parse_direction("--view", "95,0")
                .unwrap_err()
                .contains("[0, 90]")
        );
        assert!(
            parse_direction("--view", "45")
                .unwrap_err()
                .contains("THETA,PHI")
        );
    }
}
