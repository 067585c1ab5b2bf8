//! `--shard`: which block of the pair list this process matches, given (`i/n`) or taken from
//! a job array's environment (`auto`, `auto/n`). See docs/JOBS.md.

use std::collections::HashMap;
use std::ops::Range;
use std::str::FromStr;

use crate::BadInput;

/// Slurm's variables of an array task (`sbatch --array`).
const SLURM_ID: &str = "SLURM_ARRAY_TASK_ID";
const SLURM_COUNT: &str = "SLURM_ARRAY_TASK_COUNT";
const SLURM_MIN: &str = "SLURM_ARRAY_TASK_MIN";
const SLURM_STEP: &str = "SLURM_ARRAY_TASK_STEP";
/// A Kubernetes Indexed Job's pod index (the Job's `completions` is not in the environment).
const K8S_INDEX: &str = "JOB_COMPLETION_INDEX";

/// The `index`-th of `count` contiguous blocks of the pair list.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// 0-based, below `count`.
    pub index: usize,
    /// How many blocks the list is cut into.
    pub count: usize,
}

impl Shard {
    /// The shard, if `index < count`.
    fn new(index: usize, count: usize, what: &str) -> Result<Self, BadInput> {
        if count == 0 || index >= count {
            return Err(BadInput(format!(
                "{what}: shard {index} of {count}: expected 0 ≤ index < count"
            )));
        }
        Ok(Self { index, count })
    }

    /// This shard's items of a list of `len`: blocks differ in length by one at most, and
    /// together cover the list once.
    pub fn range(&self, len: usize) -> Range<usize> {
        self.index * len / self.count..(self.index + 1) * len / self.count
    }
}

/// `--shard` as written: `i/n`, `auto` or `auto/n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShardSpec {
    /// `i/n`.
    Given(Shard),
    /// From the job array's environment, with the count when given.
    Auto(Option<usize>),
}

impl FromStr for ShardSpec {
    type Err = BadInput;

    fn from_str(s: &str) -> Result<Self, BadInput> {
        let bad = || BadInput(format!("`{s}`: expected i/n (0 ≤ i < n), auto or auto/n"));
        let (i, n) = match s.split_once('/') {
            Some((i, n)) => (i.trim(), Some(n.trim().parse().map_err(|_| bad())?)),
            None => (s.trim(), None),
        };
        if i == "auto" {
            return match n {
                Some(0) => Err(bad()),
                n => Ok(Self::Auto(n)),
            };
        }
        let (i, n) = (i.parse().map_err(|_| bad())?, n.ok_or_else(bad)?);
        Shard::new(i, n, "--shard").map(Self::Given)
    }
}

impl ShardSpec {
    /// The shard, reading a job array's index (and count) from `env` for `auto`: Slurm's
    /// `SLURM_ARRAY_TASK_ID` (less `SLURM_ARRAY_TASK_MIN`, over `SLURM_ARRAY_TASK_STEP`: ids
    /// need not start at 0) and `SLURM_ARRAY_TASK_COUNT`, else a Kubernetes Indexed Job's
    /// `JOB_COMPLETION_INDEX` with the count given (`auto/n`).
    pub fn resolve(self, env: &HashMap<String, String>) -> Result<Shard, BadInput> {
        let given = match self {
            Self::Given(s) => return Ok(s),
            Self::Auto(n) => n,
        };
        let number = |name: &str| -> Result<Option<usize>, BadInput> {
            env.get(name)
                .map(|v| {
                    v.trim().parse().map_err(|_| {
                        BadInput(format!("--shard auto: {name}={v} is not a whole number"))
                    })
                })
                .transpose()
        };
        if let Some(id) = number(SLURM_ID)? {
            let min = number(SLURM_MIN)?.unwrap_or(0);
            let step = number(SLURM_STEP)?.unwrap_or(1).max(1);
            let count = match (number(SLURM_COUNT)?, given) {
                (Some(c), Some(n)) if c != n => {
                    return Err(BadInput(format!(
                        "--shard auto/{n}: the Slurm array has {c} tasks ({SLURM_COUNT})"
                    )))
                }
                (Some(c), _) | (None, Some(c)) => c,
                (None, None) => {
                    return Err(BadInput(format!(
                        "--shard auto: {SLURM_ID} is set but not {SLURM_COUNT}; give the count: --shard auto/N"
                    )))
                }
            };
            let offset = id
                .checked_sub(min)
                .filter(|o| o % step == 0)
                .ok_or_else(|| {
                    BadInput(format!(
                    "--shard auto: {SLURM_ID}={id} is not on the array's range from {min} by {step}"
                ))
                })?;
            return Shard::new(offset / step, count, "--shard auto (Slurm)");
        }
        if let Some(index) = number(K8S_INDEX)? {
            let count = given.ok_or_else(|| {
                BadInput(format!(
                    "--shard auto: {K8S_INDEX}={index} but the Job's completions are not in the environment; give them: --shard auto/N"
                ))
            })?;
            return Shard::new(index, count, "--shard auto (Kubernetes)");
        }
        Err(BadInput(format!(
            "--shard auto: not in a job array: none of {SLURM_ID} (with {SLURM_COUNT}, {SLURM_MIN}; Slurm) or {K8S_INDEX} (Kubernetes Indexed Job) is set"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(vars: &[(&str, &str)]) -> HashMap<String, String> {
        vars.iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    fn resolve(spec: &str, vars: &[(&str, &str)]) -> Result<Shard, String> {
        let spec: ShardSpec = spec.parse().map_err(|e: BadInput| e.0)?;
        spec.resolve(&env(vars)).map_err(|e| e.0)
    }

    fn shard(index: usize, count: usize) -> Result<Shard, String> {
        Ok(Shard { index, count })
    }

    #[test]
    fn given_shards_parse_and_bad_ones_do_not() {
        assert_eq!(resolve("1/3", &[]), shard(1, 3));
        assert_eq!(resolve(" 0 / 1 ", &[]), shard(0, 1));
        for bad in [
            "3/3", "0/0", "1", "a/2", "1/b", "auto/0", "auto/x", "-1/2", "",
        ] {
            assert!(resolve(bad, &[]).is_err(), "{bad}");
        }
    }

    #[test]
    fn slurm_ids_are_counted_from_the_arrays_first() {
        let vars = [(SLURM_ID, "7"), (SLURM_MIN, "5"), (SLURM_COUNT, "4")];
        assert_eq!(resolve("auto", &vars), shard(2, 4));
        assert_eq!(resolve("auto/4", &vars), shard(2, 4));
        let err = resolve("auto/3", &vars).unwrap_err();
        assert!(err.contains("4 tasks"), "{err}");
        // --array=0-6:2: ids 0, 2, 4, 6.
        let stepped = [(SLURM_ID, "4"), (SLURM_MIN, "0"), (SLURM_STEP, "2")];
        let stepped = [&stepped[..], &[(SLURM_COUNT, "4")]].concat();
        assert_eq!(resolve("auto", &stepped), shard(2, 4));
        // No MIN: ids from 0.
        assert_eq!(
            resolve("auto", &[(SLURM_ID, "0"), (SLURM_COUNT, "2")]),
            shard(0, 2)
        );
        let err = resolve("auto", &[(SLURM_ID, "1")]).unwrap_err();
        assert!(err.contains(SLURM_COUNT), "{err}");
        assert_eq!(resolve("auto/2", &[(SLURM_ID, "1")]), shard(1, 2));
        assert!(resolve(
            "auto",
            &[(SLURM_ID, "2"), (SLURM_MIN, "3"), (SLURM_COUNT, "2")]
        )
        .is_err());
        assert!(resolve("auto", &[(SLURM_ID, "2"), (SLURM_COUNT, "2")]).is_err());
        assert!(resolve("auto", &[(SLURM_ID, "x"), (SLURM_COUNT, "2")]).is_err());
    }

    #[test]
    fn kubernetes_needs_the_count() {
        assert_eq!(resolve("auto/3", &[(K8S_INDEX, "2")]), shard(2, 3));
        let err = resolve("auto", &[(K8S_INDEX, "2")]).unwrap_err();
        assert!(err.contains("auto/N"), "{err}");
        assert!(resolve("auto/2", &[(K8S_INDEX, "2")]).is_err());
        // Slurm first when both are set.
        let both = [(K8S_INDEX, "0"), (SLURM_ID, "1"), (SLURM_COUNT, "2")];
        assert_eq!(resolve("auto", &both), shard(1, 2));
    }

    #[test]
    fn no_job_array_names_what_was_looked_for() {
        let err = resolve("auto", &[("HOME", "/root")]).unwrap_err();
        for name in [SLURM_ID, SLURM_COUNT, K8S_INDEX] {
            assert!(err.contains(name), "{err}");
        }
        assert_eq!(err.lines().count(), 1);
    }

    #[test]
    fn blocks_cover_the_list_once() {
        for (len, count) in [(5, 2), (0, 3), (7, 7), (3, 5), (100, 9)] {
            let mut next = 0;
            for index in 0..count {
                let r = Shard { index, count }.range(len);
                assert_eq!(r.start, next);
                assert!(r.len() <= len / count + 1);
                next = r.end;
            }
            assert_eq!(next, len);
        }
        assert_eq!(Shard { index: 0, count: 2 }.range(5), 0..2);
    }
}
