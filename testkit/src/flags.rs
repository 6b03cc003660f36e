//! The property test behind every binary's numeric flags: [`check`] walks a clap [`Command`]
//! (every subcommand), finds each flag whose value parser yields a number (`f64`, `f32`, an
//! integer; `Option<_>` and `Vec<_>` of them parse the same type), reads its domain from its help
//! (`[range: LO <= x <= HI]`, `LO < x <= HI`; bounds may be written `2^64-1`) and parses
//! `--flag=VALUE` with the hostile values (`nan`, `NaN`, `inf`, `-inf`, `1e400`, `-1`, `1e30`,
//! 2^63-1, 2^64, empty), the domain's edges and seeded random values inside and outside it.
//! A value inside must parse; a value outside must be refused by clap with one error line naming
//! the flag (so `Cli::parse` exits 2 with it). The defaults must lie inside. A numeric flag
//! without a range in its help fails, so a new flag cannot arrive without a domain.
//!
//! It also builds the binary's struct from a whole command line with each flag, since a value
//! parser of another type than its field (`flags::int(1, 10)` is `i32`) compiles and panics only
//! when clap's derive reads the field.
//!
//! ```ignore
//! #[test]
//! fn every_numeric_flag_has_a_domain() {
//!     corridor_testkit::flags::check::<Cli>();
//! }
//! ```
use std::any::TypeId;

use clap::error::{ContextKind, ContextValue, ErrorKind};
use clap::{Arg, ArgMatches, Command, Parser};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The values every numeric flag is fed besides its edges and the random ones.
pub const HOSTILE: [&str; 10] =
    ["nan", "NaN", "inf", "-inf", "1e400", "-1", "1e30", "9223372036854775807", "18446744073709551616", ""];

/// Random values tried inside and (as many) outside each flag's domain.
const RANDOM: usize = 40;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Float { f32: bool },
    Int { min: i128, max: i128 },
}

fn kind(parser: &clap::builder::ValueParser) -> Option<Kind> {
    let id = parser.type_id();
    macro_rules! ints {
        ($($t:ty),*) => {$(
            if id == TypeId::of::<$t>() {
                return Some(Kind::Int { min: <$t>::MIN as i128, max: <$t>::MAX as i128 });
            }
        )*};
    }
    ints!(u8, u16, u32, u64, usize, i8, i16, i32, i64, isize);
    if id == TypeId::of::<f64>() {
        return Some(Kind::Float { f32: false });
    }
    if id == TypeId::of::<f32>() {
        return Some(Kind::Float { f32: true });
    }
    None
}

/// A documented domain: `lo (<|<=) x (<|<=) hi`.
#[derive(Clone, Copy, Debug)]
struct Domain {
    lo: f64,
    lo_open: bool,
    hi: f64,
    hi_open: bool,
    /// The bounds exactly, for integer flags.
    ilo: Option<i128>,
    ihi: Option<i128>,
}

/// `12`, `-0.5`, `1e6`, `2^64-1`, `2^63`.
fn bound(s: &str) -> Option<(f64, Option<i128>)> {
    if let Some(p) = s.strip_prefix("2^") {
        let (e, minus1) = match p.strip_suffix("-1") {
            Some(e) => (e, true),
            None => (p, false),
        };
        let e: u32 = e.parse().ok().filter(|e| *e < 127)?;
        let v = (1i128 << e) - i128::from(minus1);
        return Some((v as f64, Some(v)));
    }
    let f: f64 = s.parse().ok().filter(|f: &f64| f.is_finite())?;
    let i = s.parse::<i128>().ok().or_else(|| (f.fract() == 0.0 && f.abs() < 1e30).then_some(f as i128));
    Some((f, i))
}

fn domain(help: &str) -> Result<Domain, String> {
    let start = help.find("[range: ").ok_or("no `[range: LO <= x <= HI]` in its help")?;
    let rest = &help[start + "[range: ".len()..];
    let body = &rest[..rest.find(']').ok_or("unclosed [range: …]")?];
    let t: Vec<&str> = body.split_whitespace().collect();
    let open = |op: &str| match op {
        "<" => Ok(true),
        "<=" => Ok(false),
        _ => Err(format!("`{op}` in [range: {body}] is neither < nor <=")),
    };
    let [lo, op1, "x", op2, hi] = t[..] else {
        return Err(format!("[range: {body}] is not `LO <= x <= HI`"));
    };
    let (lo, ilo) = bound(lo).ok_or_else(|| format!("bad lower bound in [range: {body}]"))?;
    let (hi, ihi) = bound(hi).ok_or_else(|| format!("bad upper bound in [range: {body}]"))?;
    let d = Domain { lo, lo_open: open(op1)?, hi, hi_open: open(op2)?, ilo, ihi };
    if lo > hi {
        return Err(format!("empty [range: {body}]"));
    }
    Ok(d)
}

/// Whether `v` is a value of the flag's domain (as the type's own `FromStr` reads it).
fn inside(k: Kind, d: &Domain, v: &str) -> bool {
    match k {
        Kind::Float { f32 } => {
            let x = if f32 { v.parse::<f32>().map(f64::from) } else { v.parse::<f64>() };
            match x {
                Ok(x) if x.is_finite() => {
                    (if d.lo_open { x > d.lo } else { x >= d.lo }) && (if d.hi_open { x < d.hi } else { x <= d.hi })
                }
                _ => false,
            }
        }
        Kind::Int { min, max } => match v.parse::<i128>() {
            Ok(n) => {
                let (lo, hi) = (d.ilo.unwrap_or(i128::MIN), d.ihi.unwrap_or(i128::MAX));
                (min..=max).contains(&n) && (if d.lo_open { n > lo } else { n >= lo }) && (if d.hi_open { n < hi } else { n <= hi })
            }
            Err(_) => false,
        },
    }
}

fn next_up(x: f64) -> f64 {
    if x == 0.0 {
        f64::from_bits(1)
    } else if x > 0.0 {
        f64::from_bits(x.to_bits() + 1)
    } else {
        f64::from_bits(x.to_bits() - 1)
    }
}

fn next_down(x: f64) -> f64 {
    -next_up(-x)
}

/// Edges and seeded random values in and around the domain (each is then judged by [`inside`]).
fn samples(k: Kind, d: &Domain, rng: &mut ChaCha8Rng) -> Vec<String> {
    let mut v = Vec::new();
    match k {
        Kind::Float { .. } => {
            for x in [d.lo, d.hi, next_up(d.lo), next_down(d.lo), next_up(d.hi), next_down(d.hi)] {
                v.push(format!("{x:e}"));
            }
            let span = d.hi - d.lo;
            for i in 0..RANDOM {
                let u: f64 = rng.random();
                // Uniform in the range, and log-uniform too when it spans decades above 0.
                let x = if i % 2 == 1 && d.lo >= 0.0 && d.hi > 0.0 {
                    let a = d.lo.max(d.hi * 1e-12);
                    (a.ln() + u * (d.hi.ln() - a.ln())).exp()
                } else {
                    d.lo + u * span
                };
                v.push(if i % 3 == 0 { format!("{x:e}") } else { format!("{x}") });
                let w: f64 = rng.random_range(-12.0..12.0);
                let out = if i % 2 == 0 { d.hi + (1.0 + d.hi.abs()) * 10f64.powf(w) } else { d.lo - (1.0 + d.lo.abs()) * 10f64.powf(w) };
                v.push(format!("{out}"));
            }
        }
        Kind::Int { min, max } => {
            let lo = d.ilo.unwrap_or(min).max(min);
            let hi = d.ihi.unwrap_or(max).min(max);
            for n in [lo, hi, lo - 1, hi + 1, lo + 1, hi - 1, min, max, min - 1, max + 1] {
                v.push(n.to_string());
            }
            v.push(format!("{lo}.5"));
            v.push(format!("{lo}e0"));
            for _ in 0..RANDOM {
                v.push(rng.random_range(lo..=hi).to_string());
                let w = rng.random_range(0..=126u32);
                let off = 1 + rng.random_range(0..(1i128 << w));
                v.push(if rng.random() { hi.saturating_add(off) } else { lo.saturating_sub(off) }.to_string());
            }
        }
    }
    v
}

/// Every command in the tree with its path of names.
fn commands(cmd: &Command, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Command)>) {
    path.push(cmd.get_name().to_string());
    out.push((path.clone(), cmd.clone()));
    for sub in cmd.get_subcommands() {
        commands(sub, path, out);
    }
    path.pop();
}

/// `cmd` alone, with nothing required, so that one flag can be parsed by itself.
fn alone(cmd: Command) -> Command {
    let groups: Vec<String> = cmd.get_groups().map(|g| g.get_id().to_string()).collect();
    let mut c = cmd.subcommand_required(false).arg_required_else_help(false).mut_args(|a| a.required(false));
    for g in groups {
        c = c.mut_group(g, |g| g.required(false));
    }
    c
}

/// Checks every numeric flag of `P` (a binary's `#[derive(Parser)]` struct) and its
/// subcommands against the range its help states, and that `P` can be built from the parsed
/// value (a value parser of another type than its field panics when clap's derive reads it);
/// panics listing every failure. Returns the number of numeric flags checked (a flag shared by
/// two subcommands counts in each).
pub fn check<P: Parser>() -> usize {
    check_command(P::command(), std::any::type_name::<P>(), &|m| P::from_arg_matches(m).map(drop))
}

type Build<'a> = &'a dyn Fn(&ArgMatches) -> Result<(), clap::Error>;

fn check_command(cmd: Command, what: &str, build: Build) -> usize {
    let mut cmd = cmd;
    cmd.build();
    let mut all = Vec::new();
    commands(&cmd, &mut Vec::new(), &mut all);
    let mut failures = Vec::new();
    let mut checked = 0;
    for (path, c) in all {
        let parser = alone(c.clone());
        for arg in c.get_arguments() {
            let Some(k) = kind(arg.get_value_parser()) else { continue };
            checked += 1;
            let name = flag_name(arg);
            let at = format!("{} {name}", path.join(" "));
            let help = arg.get_help().or(arg.get_long_help()).map(|h| h.to_string()).unwrap_or_default();
            let d = match domain(&help) {
                Ok(d) => d,
                Err(e) => {
                    failures.push(format!("{at}: {e}"));
                    continue;
                }
            };
            if let Kind::Int { min, max } = k {
                if d.ilo.is_none_or(|l| l < min) || d.ihi.is_none_or(|h| h > max) {
                    failures.push(format!("{at}: its range is not within its integer type ({min}..={max})"));
                    continue;
                }
            }
            for dv in arg.get_default_values() {
                let dv = dv.to_string_lossy();
                if !inside(k, &d, &dv) {
                    failures.push(format!("{at}: default {dv} is outside its range"));
                }
            }
            if let Err(e) = typed(&cmd, &path, &token(arg, &inside_value(k, &d)), build) {
                failures.push(format!("{at}: the whole command line does not build: {e}"));
            }
            let seed = at.bytes().fold(0x00C0_FFEE_u64, |h, b| h.wrapping_mul(0x100_0000_01B3).wrapping_add(u64::from(b)));
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let values = HOSTILE.iter().map(|s| s.to_string()).chain(samples(k, &d, &mut rng));
            for v in values {
                let r = parser.clone().try_get_matches_from([path[path.len() - 1].clone(), token(arg, &v)]);
                let want = inside(k, &d, &v);
                match (want, r) {
                    (true, Ok(_)) => {}
                    // A flag that `requires` another has parsed its value when that is missed.
                    (true, Err(e)) if e.kind() == ErrorKind::MissingRequiredArgument => {}
                    (true, Err(e)) => failures.push(format!("{at}={v:?} is inside its range but refused: {e}")),
                    (false, Ok(_)) => failures.push(format!("{at}={v:?} is outside its range but accepted")),
                    (false, Err(e)) => {
                        let text = e.to_string();
                        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
                        let named = lines.first().is_some_and(|l| l.starts_with("error: ") && l.contains(&name));
                        let one = lines.len() == 1 || (lines.len() == 2 && lines[1].starts_with("For more information"));
                        let value_error = matches!(e.kind(), ErrorKind::ValueValidation | ErrorKind::InvalidValue);
                        if !(named && one && value_error) {
                            failures.push(format!("{at}={v:?} refused, but not with one line naming the flag ({:?}): {text}", e.kind()));
                        }
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "{} numeric-flag failures:\n{}", failures.len(), failures.join("\n"));
    assert!(checked > 0, "no numeric flags found");
    println!("{what}: {checked} numeric flags, each within the range its help states");
    checked
}

fn flag_name(arg: &Arg) -> String {
    match (arg.get_long(), arg.get_short()) {
        (Some(l), _) => format!("--{l}"),
        (None, Some(s)) => format!("-{s}"),
        (None, None) => arg.get_id().to_string(),
    }
}

/// The command-line word(s) giving `arg` the value `v` (`--flag=v`: a value starting with `-`
/// stays a value).
fn token(arg: &Arg, v: &str) -> String {
    if arg.is_positional() {
        v.to_string()
    } else {
        format!("{}={v}", flag_name(arg))
    }
}

/// A value inside the domain.
fn inside_value(k: Kind, d: &Domain) -> String {
    match k {
        Kind::Int { .. } => (d.ilo.unwrap_or(0) + i128::from(d.lo_open)).to_string(),
        Kind::Float { .. } => format!("{}", d.lo + (d.hi - d.lo) / 2.0),
    }
}

/// Some acceptable value for a required argument.
fn any_value(arg: &Arg) -> String {
    if let Some(p) = arg.get_possible_values().first() {
        return p.get_name().to_string();
    }
    if let Some(k) = kind(arg.get_value_parser()) {
        let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
        if let Ok(d) = domain(&help) {
            return inside_value(k, &d);
        }
    }
    "x".into()
}

fn required(c: &Command) -> Vec<String> {
    c.get_arguments().filter(|a| a.is_required_set()).map(|a| token(a, &any_value(a))).collect()
}

/// Builds `P` from a whole command line: the subcommands of `path`, each with its required
/// arguments, `flag` (and whatever it `requires`).
fn typed(root: &Command, path: &[String], flag: &str, build: Build) -> Result<(), String> {
    let mut argv = vec![path[0].clone()];
    let mut c = root;
    argv.extend(required(c));
    for name in &path[1..] {
        c = c.find_subcommand(name).ok_or_else(|| format!("no subcommand {name}"))?;
        argv.push(name.clone());
        argv.extend(required(c));
    }
    argv.push(flag.to_string());
    let at = argv.len();
    let mut leaf = c;
    while leaf.is_subcommand_required_set() {
        leaf = leaf.get_subcommands().next().ok_or("a required subcommand, but none")?;
        argv.push(leaf.get_name().to_string());
        argv.extend(required(leaf));
    }
    for _ in 0..4 {
        match root.clone().try_get_matches_from(&argv) {
            Ok(m) => {
                return match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| build(&m))) {
                    Ok(Ok(())) => Ok(()),
                    Ok(Err(e)) => Err(format!("{argv:?}: {e}")),
                    Err(p) => Err(format!("{argv:?}: {}", p.downcast_ref::<String>().cloned().unwrap_or_else(|| "panic".into()))),
                };
            }
            Err(e) if e.kind() == ErrorKind::MissingRequiredArgument => {
                // What the flag `requires` (clap names each as in its usage, `--fault <KIND>`).
                let Some(ContextValue::Strings(missing)) = e.get(ContextKind::InvalidArg) else { return Err(e.to_string()) };
                for m in missing.clone() {
                    let word = m.split_whitespace().next().unwrap_or_default().to_string();
                    let a = c.get_arguments().find(|a| flag_name(a) == word).ok_or_else(|| format!("{argv:?}: cannot supply {m}"))?;
                    argv.insert(at, token(a, &any_value(a)));
                }
            }
            Err(e) => return Err(format!("{argv:?}: {e}")),
        }
    }
    Err(format!("{argv:?}: still missing arguments"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::value_parser;

    fn cmd(arg: Arg) -> Command {
        Command::new("t").arg(arg)
    }

    fn check(c: Command) -> usize {
        check_command(c, "t", &|_| Ok(()))
    }

    #[test]
    fn ranges_are_read_from_the_help() {
        let d = domain("Wait [range: 0 < x <= 2^64-1] [default: 1]").expect("range");
        assert!(d.lo_open && !d.hi_open && d.ihi == Some(u64::MAX as i128));
        assert!(domain("no range").is_err());
        assert!(domain("[range: 0 <= y <= 1]").is_err());
    }

    #[test]
    #[should_panic(expected = "no `[range")]
    fn a_numeric_flag_without_a_range_fails() {
        check(cmd(Arg::new("x").long("x").value_parser(value_parser!(u64)).help("Count")));
    }

    #[test]
    #[should_panic(expected = "outside its range but accepted")]
    fn a_default_f64_parser_fails_even_with_a_range_in_its_help() {
        check(cmd(Arg::new("x").long("x").value_parser(value_parser!(f64)).help("Seconds [range: 0 <= x <= 10]")));
    }

    #[test]
    #[should_panic(expected = "default 11 is outside")]
    fn a_default_outside_the_range_fails() {
        let p = |s: &str| s.parse::<f64>().map_err(|e| e.to_string()).and_then(|v| if (0.0..=10.0).contains(&v) { Ok(v) } else { Err("no".into()) });
        check(cmd(Arg::new("x").long("x").value_parser(p).default_value("11").help("Seconds [range: 0 <= x <= 10]")));
    }

    #[derive(clap::Parser, Debug)]
    struct Mistyped {
        /// Count [range: 1 <= x <= 10]
        #[arg(long, default_value_t = 1, value_parser = |s: &str| s.parse::<i32>().map_err(|e| e.to_string()).and_then(|v| if (1..=10).contains(&v) { Ok(v) } else { Err("no".into()) }))]
        n: u32,
    }

    #[test]
    #[should_panic(expected = "does not build")]
    fn a_parser_of_another_type_than_its_field_fails() {
        super::check::<Mistyped>();
    }

    #[test]
    fn a_parser_that_keeps_to_its_range_passes() {
        let p = |s: &str| match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 && v <= 10.0 => Ok(v),
            _ => Err("expected 0 < x <= 10"),
        };
        let c = cmd(Arg::new("x").long("x").value_parser(p).default_value("1").help("Seconds [range: 0 < x <= 10]"))
            .subcommand(Command::new("sub").arg(Arg::new("n").long("n").value_parser(value_parser!(u8).range(1..)).help("N [range: 1 <= x <= 255]")));
        assert_eq!(check(c), 2);
    }
}
