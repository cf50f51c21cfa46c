//! Value parsers shared by every verb: each number is range-checked where clap parses it, so a bad value is
//! a usage error (exit 2) before anything is allocated, read or written.

use std::fmt::Display;
use std::str::FromStr;

fn parse<T>(s: &str, ok: impl Fn(&T) -> bool, want: &str) -> Result<T, String>
where
    T: FromStr + Display,
    T::Err: Display,
{
    let v: T = s.trim().parse().map_err(|e| format!("{e}"))?;
    if ok(&v) {
        Ok(v)
    } else {
        Err(format!("must be {want}, got {v}"))
    }
}

/// A finite number above 0 (learning rates, durations).
pub(crate) fn positive_f32(s: &str) -> Result<f32, String> {
    parse(
        s,
        |v: &f32| v.is_finite() && *v > 0.0,
        "a finite number above 0",
    )
}

/// A finite number of at least 0 (weights).
pub(crate) fn non_negative_f32(s: &str) -> Result<f32, String> {
    parse(
        s,
        |v: &f32| v.is_finite() && *v >= 0.0,
        "a finite number ≥ 0",
    )
}

/// A finite number of at least 0 (tolerances).
pub(crate) fn non_negative_f64(s: &str) -> Result<f64, String> {
    parse(
        s,
        |v: &f64| v.is_finite() && *v >= 0.0,
        "a finite number ≥ 0",
    )
}

/// A finite number above 0.
pub(crate) fn positive_f64(s: &str) -> Result<f64, String> {
    parse(
        s,
        |v: &f64| v.is_finite() && *v > 0.0,
        "a finite number above 0",
    )
}

/// A fraction in [0, 1).
pub(crate) fn fraction(s: &str) -> Result<f64, String> {
    parse(s, |v: &f64| (0.0..1.0).contains(v), "in [0, 1)")
}

/// A count of at least 1 (threads, batch sizes, sizes).
pub(crate) fn at_least_one(s: &str) -> Result<usize, String> {
    parse(s, |v: &usize| *v >= 1, "at least 1")
}

/// A count of at least 1, as u32 (fps, pixels).
pub(crate) fn at_least_one_u32(s: &str) -> Result<u32, String> {
    parse(s, |v: &u32| *v >= 1, "at least 1")
}

/// A count of at least 1, as u64 (megabytes, bytes).
pub(crate) fn at_least_one_u64(s: &str) -> Result<u64, String> {
    parse(s, |v: &u64| *v >= 1, "at least 1")
}

/// A zstd level as every verb takes it: 1..=19 (20..=22 need a window the readers may refuse).
pub(crate) fn zstd_level(s: &str) -> Result<i32, String> {
    parse(s, |v: &i32| (1..=19).contains(v), "in 1..=19")
}

/// `generate --episodes`: 1..=[`snakefarm::sim::farm::MAX_EPISODES`].
pub(crate) fn episodes(s: &str) -> Result<u64, String> {
    let max = snakefarm::sim::farm::MAX_EPISODES;
    parse(s, |v: &u64| (1..=max).contains(v), &format!("in 1..={max}"))
}

/// `generate --frames-per-episode`: 1..=[`snakefarm::sim::farm::MAX_FRAMES_PER_EPISODE`].
pub(crate) fn frames_per_episode(s: &str) -> Result<u64, String> {
    let max = snakefarm::sim::farm::MAX_FRAMES_PER_EPISODE;
    parse(s, |v: &u64| (1..=max).contains(v), &format!("in 1..={max}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_out_of_range_are_refused_with_the_range() {
        assert_eq!(positive_f32("0.001"), Ok(0.001));
        for bad in ["nan", "NaN", "inf", "-1", "0", "x"] {
            assert!(positive_f32(bad).is_err(), "{bad}");
        }
        assert_eq!(non_negative_f32("0"), Ok(0.0));
        assert!(non_negative_f32("-1").is_err() && non_negative_f32("nan").is_err());
        assert_eq!(non_negative_f64("2.5"), Ok(2.5));
        assert!(non_negative_f64("-0.1").is_err() && non_negative_f64("inf").is_err());
        assert!(positive_f64("0").is_err() && positive_f64("1e-3").is_ok());
        assert!(fraction("1").is_err() && fraction("0").is_ok() && fraction("-0.1").is_err());
        assert_eq!(
            at_least_one("0"),
            Err("must be at least 1, got 0".to_owned())
        );
        assert!(at_least_one_u32("0").is_err() && at_least_one_u64("1").is_ok());
        assert_eq!(zstd_level("19"), Ok(19));
        for bad in ["0", "20", "99", "-1"] {
            assert!(zstd_level(bad).is_err(), "{bad}");
        }
        assert!(episodes("1000000000000").is_err() && episodes("2").is_ok());
        assert!(frames_per_episode("1000000000000").is_err() && frames_per_episode("0").is_err());
    }
}
