//! Asking the running daemon over one of its request-response services (`pipebot mission …`
//! on `pipebot/mission/control`, `pipebot probe …` on `pipebot/probe/control`): the bus the
//! configuration names, one call, its answer — or the one line that says why none came
//! (exit 1), the configuration's error being a usage error (exit 2).

use std::path::Path;
use std::time::Duration;

use pipebot_daemon::exit::Exit;
use pipebot_msgs::BusMessage;

/// Longest wait for the daemon's answer that `--timeout` accepts, s.
pub const MAX_TIMEOUT_S: f64 = 600.0;

/// Checks a `--timeout` of `timeout_s`: the one-line usage error when it is not
/// 0 < S <= [`MAX_TIMEOUT_S`].
pub fn check_timeout(timeout_s: f64) -> Result<(), Exit> {
    if timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= MAX_TIMEOUT_S {
        Ok(())
    } else {
        Err(Exit::usage(format_args!(
            "--timeout {timeout_s} is out of range, expected 0 < S <= {MAX_TIMEOUT_S}"
        )))
    }
}

/// Sends `request` to `service` of the daemon on the bus of the configuration `config` (as
/// `--config`), as the bus node `node_name`, and waits up to `timeout_s` for the answer. With
/// no server on the bus (yet) the call gives up after `no_server_s` if that is shorter (it
/// still reaches a daemon that comes up meanwhile): a long wait is for a daemon that is there.
pub fn call<Req: BusMessage, Resp: BusMessage>(
    config: Option<&Path>,
    node_name: &str,
    service: &'static str,
    request: Req,
    timeout_s: f64,
    no_server_s: f64,
) -> Result<Resp, Exit> {
    let loaded = pipebot_config::Config::load(pipebot_config::find_config_file(config).as_deref())
        .map_err(Exit::usage)?;
    let mut opts = pipebot_daemon::bus_options(&loaded.config, node_name);
    // Tools may run as another user; cleaning up is the daemon's job.
    opts.cleanup_dead_nodes = false;
    pipebot_bus::Bus::open(&opts)
        .and_then(|bus| {
            let mut client = bus.client::<Req, Resp>(service)?;
            let wait = if client.server_count() == 0 {
                timeout_s.min(no_server_s)
            } else {
                timeout_s
            };
            client.call(request, Duration::from_secs_f64(wait))
        })
        .map_err(Exit::failure)
}
