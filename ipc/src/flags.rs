//! Value parsers for the numeric command-line flags of every corridor binary.
//!
//! Every numeric flag has a domain, written in its `--help` as `[range: LO <= x <= HI]` (or
//! `LO < x <= HI`) and enforced by one of these parsers while clap reads the command line: NaN,
//! ±∞, a number outside the range or too large for its type, and an empty value are refused with
//! clap's one error line naming the flag (exit 2), instead of a panic later in the run or a
//! silent clamp. Every range has a finite upper bound, chosen so that conversions such as
//! `(ms * 1e6) as u64` or `Duration::from_secs_f64` cannot overflow and no count allocates
//! absurdly.
//!
//! ```text
//! #[derive(clap::Parser)]
//! struct Args {
//!     /// Seconds to wait [range: 0 <= x <= 3600]
//!     #[arg(long, default_value_t = 30.0, value_parser = corridor_ipc::flags::real(0.0, 3600.0))]
//!     wait_s: f64,
//!     /// Episodes [range: 1 <= x <= 1000000]
//!     #[arg(long, default_value_t = 5, value_parser = corridor_ipc::flags::int::<u32>(1, 1_000_000))]
//!     episodes: u32,
//! }
//! ```
//! Name the integer type (`int::<u32>`): clap does not tie the parser to the field, and a
//! literal alone makes it `i32`, which compiles and panics when the field is read.
//!
//! `corridor_testkit::flags::check` reads each flag's range from its help and checks that the
//! parser accepts exactly that range; every binary's tests run it over its whole command.
use std::fmt::Display;
use std::str::FromStr;

/// A finite `f64` in `lo <= x <= hi` (help: `[range: lo <= x <= hi]`).
pub fn real(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| match s.parse::<f64>() {
        Ok(v) if v.is_finite() && lo <= v && v <= hi => Ok(v),
        _ => Err(format!("expected a number, {lo} <= x <= {hi}")),
    }
}

/// A finite `f64` in `lo < x <= hi` (help: `[range: lo < x <= hi]`): periods, rates and
/// magnitudes that must not be zero.
pub fn above(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| match s.parse::<f64>() {
        Ok(v) if v.is_finite() && lo < v && v <= hi => Ok(v),
        _ => Err(format!("expected a number, {lo} < x <= {hi}")),
    }
}

/// An integer of type `T` in `lo <= x <= hi` (help: `[range: lo <= x <= hi]`).
pub fn int<T>(lo: T, hi: T) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: FromStr + PartialOrd + Display + Copy + Send + Sync + 'static,
{
    move |s: &str| match s.parse::<T>() {
        Ok(v) if lo <= v && v <= hi => Ok(v),
        _ => Err(format!("expected an integer, {lo} <= x <= {hi}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parsers_take_their_range_and_nothing_else() {
        let p = real(0.0, 10.0);
        assert_eq!(p("0"), Ok(0.0));
        assert_eq!(p("10"), Ok(10.0));
        for bad in ["nan", "inf", "-inf", "1e400", "-1", "10.000001", "", "x"] {
            assert!(p(bad).is_err(), "{bad}");
        }
        let p = above(0.0, 1.0);
        assert!(p("0").is_err() && p("1e-300").is_ok() && p("1").is_ok() && p("1.1").is_err());
        let p = int::<u64>(1, 100);
        assert!(p("0").is_err() && p("1").is_ok() && p("100").is_ok() && p("101").is_err());
        assert!(p("1.5").is_err() && p("-1").is_err() && p("18446744073709551616").is_err());
        assert_eq!(int(0, u64::MAX)("18446744073709551615"), Ok(u64::MAX));
    }
}
