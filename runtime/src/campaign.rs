//! `pipebot campaign`: many lockstep missions over generated worlds and seeds, in parallel
//! over the cores (the library is `pipebot_lockstep::campaign`, the notes
//! docs/campaigns.md).

use std::path::Path;
use std::process::ExitCode;

use clap::Args;
use pipebot_lockstep::campaign::{CampaignOptions, run_campaign, run_mission};
use pipebot_lockstep::worlds::WorldLimits;

use pipebot_daemon::exit::{Exit, verdict};

/// Most missions one campaign runs.
pub const MAX_MISSIONS: u64 = 1_000_000;
/// Most threads one campaign runs.
pub const MAX_JOBS: usize = 1024;

/// `pipebot campaign …`.
#[derive(Debug, Args)]
pub struct CampaignArgs {
    /// Missions to run (default 100, or 1 with --seed).
    #[arg(long, value_name = "N")]
    pub missions: Option<u64>,
    /// The first mission's seed (world, plant, localizer); missions take S, S+1, …; given
    /// alone, re-runs that one mission (default 1).
    #[arg(long, value_name = "S",
          value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Missions run at once (default: the machine's cores).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// Mission speed, m/s (default: 0.1 for even seeds, 0.3 for odd ones).
    #[arg(long, value_name = "M/S")]
    pub speed: Option<f64>,
    /// Longest generated world, m (5–500; default 500).
    #[arg(long, value_name = "M")]
    pub max_length: Option<f64>,
    /// One JSON object (the report with every mission) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The campaign `args` ask for on top of `config`; the error is the one-line usage message
/// (exit 2), naming the flag.
pub fn options(
    args: &CampaignArgs,
    config: pipebot_config::Config,
) -> Result<CampaignOptions, String> {
    let missions = args
        .missions
        .unwrap_or(if args.seed.is_some() { 1 } else { 100 });
    let first_seed = args.seed.unwrap_or(1);
    check_missions(first_seed, missions, MAX_MISSIONS)?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    check_jobs(jobs, MAX_JOBS)?;
    if let Some(v) = args.speed
        && !(v.is_finite() && v > 0.0 && v <= 3.0)
    {
        return Err(format!(
            "--speed {v} is out of range, expected 0 < M/S <= 3 (mission.speed_m_s)"
        ));
    }
    let mut limits = WorldLimits::default();
    if let Some(m) = args.max_length {
        if !(m.is_finite() && (limits.min_length_m..=limits.max_length_m).contains(&m)) {
            return Err(format!(
                "--max-length {m} is out of range, expected 5 to 500 (m)"
            ));
        }
        limits.max_length_m = m;
    }
    Ok(CampaignOptions {
        first_seed,
        missions,
        jobs,
        speed_m_s: args.speed,
        limits,
        config,
        ..CampaignOptions::default()
    })
}

/// `--missions` within 1 to `max`, and seeds `first` to `first + missions − 1` within what a
/// TOML integer holds; the error names the flag (shared with `pipebot soak`).
pub fn check_missions(first: u64, missions: u64, max: u64) -> Result<(), String> {
    if !(1..=max).contains(&missions) {
        return Err(format!(
            "--missions {missions} is out of range, expected 1 to {max}"
        ));
    }
    if first
        .checked_add(missions - 1)
        .is_none_or(|last| last > i64::MAX as u64)
    {
        return Err(format!(
            "--seed {first} with --missions {missions} runs past seed 2^63-1"
        ));
    }
    Ok(())
}

/// `--jobs` within 1 to `max`; the error names the flag.
pub fn check_jobs(jobs: usize, max: usize) -> Result<(), String> {
    if (1..=max).contains(&jobs) {
        Ok(())
    } else {
        Err(format!(
            "--jobs {jobs} is out of range, expected 1 to {max}"
        ))
    }
}

/// Runs the campaign; exits 0 when every mission reached B, 1 otherwise, 2 on bad arguments
/// or configuration.
pub fn main(config: Option<&Path>, args: &CampaignArgs) -> Result<ExitCode, Exit> {
    let loaded = pipebot_config::Config::load(pipebot_config::find_config_file(config).as_deref())
        .map_err(Exit::usage)?;
    let opts = options(args, loaded.config).map_err(Exit::Usage)?;
    let (first_seed, missions) = (opts.first_seed, opts.missions);
    let report = if missions == 1 {
        // One mission (a failure's re-run): on this thread, no pool.
        let o = run_mission(first_seed, &opts);
        pipebot_lockstep::campaign::CampaignReport::new(vec![o])
    } else {
        let done = std::sync::atomic::AtomicU64::new(0);
        let quiet = args.json;
        run_campaign(&opts, |o| {
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if !quiet {
                eprintln!(
                    "[{n}/{missions}] seed {} {:.1} m/s {}: {}",
                    o.seed,
                    o.speed_m_s,
                    if o.reached_b { "B" } else { "FAILED" },
                    o.final_state
                );
            }
        })
    };
    let printed = if args.json {
        let text = serde_json::to_string(&report)
            .map_err(|e| Exit::failure(format_args!("campaign report: {e}")))?;
        crate::outln!("{text}")
    } else {
        crate::out!("{report}")
    };
    let code = verdict(report.reached_b == report.missions);
    Ok(crate::output::exit_code(printed, code))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(missions: Option<u64>, seed: Option<u64>) -> CampaignArgs {
        CampaignArgs {
            missions,
            seed,
            jobs: Some(2),
            speed: None,
            max_length: None,
            json: false,
        }
    }

    #[test]
    fn a_seed_alone_is_one_mission_and_bad_flags_are_named() {
        let config = pipebot_config::Config::default;
        let one = options(&args(None, Some(17)), config()).expect("valid");
        assert_eq!((one.first_seed, one.missions), (17, 1));
        let many = options(&args(None, None), config()).expect("valid");
        assert_eq!((many.first_seed, many.missions), (1, 100));
        let e = options(&args(Some(0), None), config()).unwrap_err();
        assert!(e.starts_with("--missions 0 "), "{e}");
        let e = options(&args(Some(2), Some(i64::MAX as u64)), config()).unwrap_err();
        assert!(e.starts_with("--seed "), "{e}");
        for (speed, ok) in [(0.3, true), (0.0, false), (f64::NAN, false), (4.0, false)] {
            let a = CampaignArgs {
                speed: Some(speed),
                ..args(None, None)
            };
            assert_eq!(options(&a, config()).is_ok(), ok, "--speed {speed}");
        }
        let a = CampaignArgs {
            max_length: Some(4.0),
            ..args(None, None)
        };
        assert!(
            options(&a, config())
                .unwrap_err()
                .starts_with("--max-length 4 ")
        );
        let a = CampaignArgs {
            jobs: Some(0),
            ..args(None, None)
        };
        assert!(options(&a, config()).unwrap_err().starts_with("--jobs 0 "));
    }
}
