//! `run`: the daemon from its configuration to its exit code: the components selected, the
//! bus's daemon mark held, a second daemon on the same components refused, the supervisor
//! run, systemd told, and whatever runs beside it (a [`Companion`]) given its say.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;

use pipebot_bus::BusOptions;
use pipebot_config::{Config, Loaded};
use pipebot_route::RouteMap;

use crate::component::Spec;
use crate::exit::{Exit, verdict};
use crate::supervisor::{Event, Handle, Outcome, Supervisor};
use crate::{logging, notify};

/// Loads and validates the configuration (`explicit`, else `$PIPEBOT_CONFIG`, else
/// /etc/pipebot/pipebot.toml if it exists, else the defaults); the error is the one-line
/// usage error (file:line: key: what is expected, exit code 2).
pub fn load_config(explicit: Option<&std::path::Path>) -> Result<Loaded, Exit> {
    let file = pipebot_config::find_config_file(explicit);
    Config::load(file.as_deref()).map_err(Exit::usage)
}

/// Loads and validates the route map the configuration names; the error is the one-line
/// usage error (route map: file:line:col: key: what is expected, exit code 2).
pub fn load_route(loaded: &Loaded) -> Result<Option<pipebot_route::RouteMap>, Exit> {
    let Some(path) = loaded.route_map_path() else {
        return Ok(None);
    };
    pipebot_route::RouteMap::load(&path)
        .map(Some)
        .map_err(|e| Exit::usage(format_args!("route map: {e}")))
}

/// The bus options a configuration describes.
pub fn bus_options(config: &Config, node_name: &str) -> BusOptions {
    BusOptions {
        root: Some(config.bus.root.clone()),
        prefix: Some(config.bus.prefix.clone()),
        node_name: node_name.to_owned(),
        cleanup_dead_nodes: true,
    }
}

/// The components a `pipebot run` with `only` and these `specs` runs: the specs' names, and
/// the controller where the driver thread hosts it (`mcu` and `controller` in one process).
pub fn components_run(only: Option<&str>, specs: &[crate::component::Spec]) -> Vec<String> {
    let mut names: Vec<String> = specs.iter().map(|s| s.name.to_owned()).collect();
    let controller = only.is_none_or(|o| o.split(',').any(|n| n.trim() == "controller"));
    if controller && !names.iter().any(|n| n == "controller") {
        names.push("controller".to_owned());
    }
    names
}

/// Refuses a second daemon on a bus where a live one already runs any of the components
/// this one would start (`ours`) (`--only` on disjoint components is a split deployment and runs).
/// Called with this process's daemon mark held: of two daemons started at once, the one
/// whose mark is younger refuses (it looks again once no node is half-way through its creation). What a live daemon
/// runs: the components its command line asked for and the component nodes it holds (its
/// recorder, its console).
fn second_daemon_check(opts: &BusOptions, ours: &[String]) -> Result<(), String> {
    clash_with_older_daemons(opts, ours)?;
    // A daemon whose mark is older than ours may not have been visible yet: iceoryx2 stamps a
    // node's id before it creates the node's files, and lists it only once they are all
    // there. Looked at again once no node of a live process is half-way there, the younger
    // of two daemons started at once always refuses.
    let config = opts.iceoryx2_config().map_err(|e| e.to_string())?;
    std::thread::sleep(MARK_SETTLE_MIN);
    let end = std::time::Instant::now() + MARK_SETTLE_MAX;
    while !pipebot_bus::cleanup::nodes_being_created(&config).is_empty()
        && std::time::Instant::now() < end
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    clash_with_older_daemons(opts, ours)
}

/// Longer than a daemon's id takes to its first file on the bus (a few system calls).
const MARK_SETTLE_MIN: std::time::Duration = std::time::Duration::from_millis(10);

/// At most this long for the nodes of other processes half-way through their creation.
const MARK_SETTLE_MAX: std::time::Duration = std::time::Duration::from_millis(500);

/// [`second_daemon_check`]'s look at the bus: which older live daemon runs one of `ours`.
fn clash_with_older_daemons(opts: &BusOptions, ours: &[String]) -> Result<(), String> {
    let config = opts.iceoryx2_config().map_err(|e| e.to_string())?;
    let daemons = pipebot_bus::live_daemons(&config);
    let me = std::process::id();
    let Some(mine) = daemons.iter().find(|d| d.pid == me) else {
        return Ok(());
    };
    let known = |n: &str| ours.iter().any(|o| o == n);
    let mut clashes = Vec::new();
    for d in daemons.iter().filter(|d| d.pid != me && d.older_than(mine)) {
        let mut theirs: Vec<String> = match pipebot_bus::started_with(d.pid) {
            Some(pipebot_bus::StartedWith::Only(list)) => list,
            Some(pipebot_bus::StartedWith::Default) => {
                components_run(None, &crate::components::all())
            }
            None => Vec::new(),
        };
        theirs.extend(d.nodes.iter().cloned());
        let mut both: Vec<&str> = theirs
            .iter()
            .map(String::as_str)
            .filter(|n| known(n))
            .collect();
        both.sort_unstable();
        both.dedup();
        if !both.is_empty() {
            clashes.push(format!("pid {} runs {}", d.pid, both.join(", ")));
        }
    }
    if clashes.is_empty() {
        return Ok(());
    }
    Err(format!(
        "a pipebot daemon already runs components this one would start on this bus ({}, prefix \
         {}): {}; stop it first, or start only other components here with --only",
        config.global.root_path(),
        config.global.prefix,
        clashes.join("; "),
    ))
}

/// What the daemon runs: the configuration and the route map it names, `--only`, `--record`.
pub struct RunRequest {
    /// The loaded configuration.
    pub loaded: Loaded,
    /// The route map the configuration names, loaded and checked.
    pub route: Option<RouteMap>,
    /// Comma-separated components to run in this process (`--only`); `None`: all of them.
    pub only: Option<String>,
    /// Record every topic to this MCAP file (`--record`), whatever `recorder.enabled` says.
    pub record: Option<PathBuf>,
}

/// What runs beside the daemon in its process and has a say in its outcome: the simulated
/// world of `pipebot run --sim` (a virtual MCU, the mission's referee, the console), which the
/// tools supply so that the daemon links no simulator.
pub trait Companion {
    /// The network the mission runs on instead of the configured route map's (the simulated
    /// robot is given the map of the network it is in); the mission then starts by itself.
    fn mission_route(&self) -> Option<&RouteMap>;
    /// The components it adds (their nodes count as this daemon's for the check against a
    /// second daemon on the bus).
    fn components(&self) -> Vec<Spec>;
    /// Starts it, before the components: it may point the configuration at its serial port.
    fn start(&mut self, config: &mut Config) -> Result<(), Exit>;
    /// Its thread beside the supervisor (`stop` ends the daemon, `quit` is set once the
    /// supervisor has stopped).
    fn spawn(
        &mut self,
        stop: Handle,
        bus: BusOptions,
        config: &Config,
        quit: Arc<AtomicBool>,
    ) -> Option<JoinHandle<()>>;
    /// After the daemon stopped and the thread ended: its verdict (an exit code, or the error
    /// that ended it), which replaces the daemon's own outcome when it is `Some`.
    fn finish(&mut self) -> Option<Result<ExitCode, Exit>>;
}

/// Runs the daemon until SIGINT/SIGTERM (or a component gives up, or the companion stops
/// it): supervises the components, tells systemd, keeps its watchdog; the exit code, or the
/// error that kept it from running.
pub fn run(
    request: RunRequest,
    mut companion: Option<&mut dyn Companion>,
) -> Result<ExitCode, Exit> {
    let RunRequest {
        mut loaded,
        route,
        only,
        record,
    } = request;
    let only = only.as_deref();
    // Every component reads the probes' record where the config file's directory puts it.
    loaded.config.probes.calibration_file = loaded.probe_calibration_path();
    logging::init(&loaded.config.log);
    // Bench-only keys (motor.arm_without_watchdog, watchdog.manual): refused under systemd
    // (INVOCATION_ID or NOTIFY_SOCKET set), a WARN line per key and layer otherwise.
    match loaded.bench_only_check(std::env::vars_os()) {
        Ok(warnings) => warnings.iter().for_each(|w| tracing::warn!("{w}")),
        Err(line) => return Err(Exit::usage(line)),
    }
    let sim_route = companion.as_ref().and_then(|c| c.mission_route().cloned());
    let mission_route = sim_route.clone().or(route.clone()).map(Arc::new);
    if sim_route.is_some() {
        loaded.config.mission.autostart = true;
    }
    let start = pipebot_controller::StartPipe::of(route.as_ref().or(sim_route.as_ref()));
    let mut specs = crate::components::select(only, start, mission_route).map_err(Exit::usage)?;
    // The recorder runs when enabled, named in --only, or asked for with --record.
    if let Some(file) = record {
        specs.retain(|s| s.name != "recorder");
        specs.push(crate::components::recorder(Some(file)));
    } else if loaded.config.recorder.enabled && only.is_none() {
        specs.push(crate::components::recorder(None));
    }
    if specs.iter().any(|s| s.name == "recorder") {
        crate::recorder::check_config(&loaded.config).map_err(Exit::usage)?;
    }
    // The live view runs when enabled (`run --foxglove` sets it) or named in --only.
    if loaded.config.foxglove.enabled && only.is_none() {
        specs.push(crate::components::foxglove());
    }
    if specs.iter().any(|s| s.name == "foxglove") {
        crate::foxglove::check_config(&loaded.config).map_err(Exit::usage)?;
    }
    // The probe service and the measurement at the stops run when the probes are enabled
    // (or when named in --only).
    if loaded.config.probes.enabled && only.is_none() {
        specs.push(crate::components::probes());
        specs.push(crate::components::measurement());
    }
    // Open the bus once up front as this process's daemon mark, held until the daemon stops:
    // cleans up after a killed predecessor, fails early with one clear message if the bus is
    // unusable, and tells the subscribers in other daemon processes (`--only`) that this
    // process's publishers are the daemon's (pipebot_bus::daemon). Then, before anything
    // else starts, a daemon already running these components on this bus is refused.
    let _daemon_mark =
        pipebot_bus::daemon::DaemonMark::hold(&bus_options(&loaded.config, "pipebot"))
            .map_err(Exit::failure)?;
    let mut starting = components_run(only, &specs);
    let extra = companion
        .as_ref()
        .map(|c| c.components())
        .unwrap_or_default();
    starting.extend(extra.iter().map(|s| s.name.to_owned()));
    second_daemon_check(&bus_options(&loaded.config, "pipebot"), &starting).map_err(Exit::usage)?;
    if let Some(c) = companion.as_mut() {
        c.start(&mut loaded.config)?;
        specs.extend(extra);
    }
    let config = Arc::new(loaded.config);
    let opts = bus_options(&config, "pipebot");
    let names: Vec<&str> = specs.iter().map(|s| s.name).collect();
    tracing::info!(
        config = %loaded.file.as_ref().map_or("compiled-in defaults".into(), |f| f.display().to_string()),
        bus = %config.bus.root.display(),
        components = %names.join(","),
        "pipebot starting"
    );
    let supervisor = Supervisor::new(config.clone(), opts.clone(), specs);
    supervisor
        .stop_on_signals()
        .map_err(|e| Exit::failure(format_args!("cannot install the signal handlers: {e}")))?;
    let quit = Arc::new(AtomicBool::new(false));
    let beside = companion
        .as_mut()
        .and_then(|c| c.spawn(supervisor.handle(), opts.clone(), &config, quit.clone()));
    let keeper = crate::sdwatchdog::spawn(supervisor.liveness(), opts.clone(), quit.clone());
    let mut started = std::collections::BTreeSet::new();
    let total = names.len();
    let outcome = supervisor.run(|ev| match ev {
        Event::Started(name) if started.insert(*name) && started.len() == total => {
            tracing::info!("all components up");
            notify::ready(&format!("running: {}", names.join(", ")));
        }
        Event::StopRequested => notify::stopping(),
        Event::GaveUp(name, _) => notify::status(&format!("{name} failed; stopping")),
        _ => {}
    });
    quit.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(r) = beside {
        let _ = r.join();
    }
    if let Some(k) = keeper {
        let _ = k.join();
    }
    if let Some(verdict) = companion.as_mut().and_then(|c| c.finish()) {
        return verdict;
    }
    Ok(match outcome {
        Outcome::Stopped => {
            tracing::info!("pipebot stopped");
            ExitCode::SUCCESS
        }
        Outcome::StopTimedOut(late) => {
            tracing::error!(components = ?late, "did not stop in time; exiting anyway");
            ExitCode::SUCCESS
        }
        Outcome::Failed(name, why) => {
            tracing::error!(component = name, "gave up: {why}");
            verdict(false)
        }
    })
}
