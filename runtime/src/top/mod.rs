//! `pipebot top`: the live terminal view of a running daemon: every pipebot topic
//! with its rate (from the samples' own stamps), the age of its last sample and its
//! publisher and subscriber counts; the serial link, the watchdog's safety state, the
//! controller, the pose along the route, the mission and the components; alarms highlighted.
//!
//! Like every diagnostic tool it polls plain subscribers and opens no event listener, so
//! attaching it costs the publishers nothing. `--once` prints one plain-text snapshot.
//!
//! * [`model`]: the snapshot as data and the wording of every field,
//! * [`gather`]: the snapshot from the bus,
//! * [`view`]: the terminal UI (ratatui over crossterm: plain escape codes, no mouse, so it
//!   works over ssh),
//! * [`text`]: the `--once` format.

pub mod gather;
pub mod model;
pub mod text;
pub mod view;

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusError};

use gather::{Gatherer, Inventory};
use pipebot_daemon::exit::Exit;
use pipebot_daemon::logging;

/// How often the subscribers are drained, ms: well inside the 160 ms the IMU's 32-sample
/// queue holds at 200 Hz.
const POLL_MS: u64 = 20;
/// How often the publisher/subscriber counts are re-read and new topics attached, ms.
const REFRESH_MS: u64 = 1000;

/// Arguments of `pipebot top`.
#[derive(Debug, clap::Args)]
pub struct TopArgs {
    /// Gather for --window seconds, print one plain-text snapshot (no escape codes) and exit
    /// (1 when no daemon is on the bus).
    #[arg(long)]
    pub once: bool,
    /// Window the rates are judged over, s (with --once: how long to gather).
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub window: f64,
    /// Screen refreshes per second of the terminal UI.
    #[arg(long, default_value_t = 5.0, value_name = "HZ")]
    pub refresh_hz: f64,
}

/// Runs `pipebot top`.
pub fn main(config: Option<&Path>, args: &TopArgs) -> Result<ExitCode, Exit> {
    logging::init_tool();
    if !(args.window.is_finite() && (0.1..=60.0).contains(&args.window)) {
        return Err(Exit::usage(format_args!(
            "--window {} is out of range, expected 0.1 to 60 s",
            args.window
        )));
    }
    if !(args.refresh_hz.is_finite() && (1.0..=30.0).contains(&args.refresh_hz)) {
        return Err(Exit::usage(format_args!(
            "--refresh-hz {} is out of range, expected 1 to 30",
            args.refresh_hz
        )));
    }
    // Refused before touching the bus: raw mode on a pipe would only print garbage.
    let terminal = std::io::stdout().is_terminal() && std::io::stdin().is_terminal();
    if !args.once && !terminal {
        return Err(Exit::usage(
            "top needs a terminal (stdin and stdout must be a TTY; over ssh: `ssh -t`); for a \
             plain-text snapshot use `pipebot top --once`",
        ));
    }
    let loaded = pipebot_config::Config::load(pipebot_config::find_config_file(config).as_deref())
        .map_err(Exit::usage)?;
    let mut opts = pipebot_daemon::bus_options(&loaded.config, "pipebot-top");
    // Tools may run as another user; cleaning up is the daemon's job.
    opts.cleanup_dead_nodes = false;
    let bus = Bus::open(&opts).map_err(Exit::failure)?;
    let bus_name = format!(
        "{} (prefix {})",
        loaded.config.bus.root.display(),
        loaded.config.bus.prefix
    );
    let gatherer = Gatherer::new(bus_name, args.window);
    let result = if args.once {
        once(&bus, gatherer, args.window)
    } else {
        tui(&bus, &opts, gatherer, args.refresh_hz)
    };
    result.map_err(Exit::Failure)
}

/// A flag that SIGINT/SIGTERM set (in the UI, raw mode turns Ctrl-C into a key instead).
fn interrupted() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, flag.clone());
    }
    flag
}

fn no_daemon(bus_name: &str) -> String {
    format!(
        "no pipebot daemon on the bus at {bus_name}: no topic has a publisher (start one with \
         `pipebot run`, or point --config / PIPEBOT__BUS__ROOT and PIPEBOT__BUS__PREFIX at its bus)"
    )
}

/// `--once`: gather for `window_s`, print the snapshot (the error: no daemon on the bus, or
/// the bus failed).
fn once(bus: &Bus, mut g: Gatherer, window_s: f64) -> Result<ExitCode, String> {
    let stop = interrupted();
    let err = |e: BusError| e.to_string();
    g.apply(bus, Inventory::read(bus).map_err(err)?)
        .map_err(err)?;
    let first = g.snapshot(pipebot_bus::monotonic_ns());
    if !first.daemon_present() {
        return Err(no_daemon(&first.bus));
    }
    // Only polling while gathering: reading the inventory takes long enough for the
    // short queues (8 samples = 40 ms of controller status) to overflow.
    let end = Instant::now() + Duration::from_secs_f64(window_s);
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        g.poll().map_err(err)?;
        std::thread::sleep(Duration::from_millis(POLL_MS));
    }
    g.poll().map_err(err)?;
    // Ages and rates as of the last poll; the counts read just after it.
    let now = pipebot_bus::monotonic_ns();
    g.set_counts(Inventory::read(bus).map_err(err)?);
    let snap = g.snapshot(now);
    if !snap.daemon_present() {
        return Err(no_daemon(&snap.bus));
    }
    // A closed pipe (`| head`) ends it quietly; another write error is reported.
    Ok(crate::output::exit_code(
        crate::output::text(&text::render(&snap)),
        ExitCode::SUCCESS,
    ))
}

/// Leaves raw mode and the alternate screen however the UI ends (return, error, panic: the
/// panic hook `ratatui::try_init` installs restores too).
struct TerminalGuard;

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        ratatui::restore();
        let _ = crossterm::execute!(std::io::stdout(), crossterm::cursor::Show);
    }
}

/// The live UI: polls the bus every [`POLL_MS`], redraws `refresh_hz` times a second, takes
/// the inventory a thread reads once a second, quits on q, Esc, Ctrl-C or SIGTERM.
fn tui(
    bus: &Bus,
    opts: &pipebot_bus::BusOptions,
    mut g: Gatherer,
    refresh_hz: f64,
) -> Result<ExitCode, String> {
    let stop = interrupted();
    let err = |e: BusError| e.to_string();
    // Read once before the screen is taken, so a bus error prints plainly.
    g.apply(bus, Inventory::read(bus).map_err(err)?)
        .map_err(err)?;
    let (inventory, thread) = gather::spawn_inventory(
        opts.named("pipebot-top-inventory"),
        Duration::from_millis(REFRESH_MS),
        stop.clone(),
    );
    let result = ui_loop(bus, &mut g, refresh_hz, &stop, &inventory);
    stop.store(true, Ordering::Relaxed);
    let _ = thread.join();
    result
}

fn ui_loop(
    bus: &Bus,
    g: &mut Gatherer,
    refresh_hz: f64,
    stop: &AtomicBool,
    inventory: &std::sync::mpsc::Receiver<Result<Inventory, String>>,
) -> Result<ExitCode, String> {
    use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    let err = |e: BusError| e.to_string();
    let mut terminal = {
        let t = ratatui::try_init();
        // Made before the check so a half-done set-up (raw mode on, no alternate screen) is
        // undone too.
        let guard = TerminalGuard;
        match t {
            Ok(t) => (t, guard),
            Err(e) => return Err(format!("cannot set up the terminal: {e}")),
        }
    };
    let redraw = Duration::from_secs_f64(1.0 / refresh_hz);
    let mut next_draw = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        g.poll().map_err(err)?;
        while let Ok(inv) = inventory.try_recv() {
            g.apply(bus, inv?).map_err(err)?;
        }
        let now = Instant::now();
        if now >= next_draw {
            let snap = g.snapshot(pipebot_bus::monotonic_ns());
            terminal
                .0
                .draw(|f| view::render(f, &snap))
                .map_err(|e| format!("drawing the screen: {e}"))?;
            next_draw = now + redraw;
        }
        // Input waits at most one poll period, so the queues are drained in time.
        if event::poll(Duration::from_millis(POLL_MS))
            .map_err(|e| format!("terminal input: {e}"))?
            && let Event::Key(k) = event::read().map_err(|e| format!("terminal input: {e}"))?
            && k.kind == KeyEventKind::Press
        {
            let ctrl_c =
                k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
            if ctrl_c || matches!(k.code, KeyCode::Char('q' | 'Q') | KeyCode::Esc) {
                break;
            }
        }
    }
    drop(terminal);
    Ok(ExitCode::SUCCESS)
}
