//! The daemon's `foxglove` component: `[foxglove]`'s topics served live over the Foxglove
//! WebSocket protocol on `foxglove.address` (docs/foxglove.md). Not critical: a server that
//! cannot listen (the port taken) fails with the address named and is retried; the mission
//! goes on.

use std::time::Duration;

use pipebot_config::Config;
use pipebot_foxglove::{FoxgloveServer, ServeOptions, Stats};
use pipebot_msgs::ComponentState;

use crate::component::{Component, Context};

/// How often the bus side drains the subscribers: well inside the shortest topic queue
/// (IMU: 32 samples at 200 Hz = 160 ms), as the recorder's.
pub const POLL: Duration = Duration::from_millis(10);

/// How often the drop counters are looked at (and a WARN line written when they rose).
const REPORT_EVERY: Duration = Duration::from_secs(5);

/// Checks `[foxglove]` against pipebot's topics (the config crate does not know them); the
/// error names the key at fault.
pub fn check_config(config: &Config) -> Result<(), String> {
    for (i, t) in config.foxglove.topics.iter().enumerate() {
        if pipebot_msgs::topics::by_name(t).is_none() {
            return Err(format!(
                "foxglove.topics[{i}]: {}",
                pipebot_foxglove::unknown_topic(t)
            ));
        }
    }
    Ok(())
}

/// The server's options from `[foxglove]`; the error names the key at fault.
pub fn options(config: &Config) -> Result<ServeOptions, String> {
    let f = &config.foxglove;
    let address = f.address.parse().map_err(|_| {
        format!(
            "foxglove.address: {:?} is not an IP address and port",
            f.address
        )
    })?;
    let mut o = ServeOptions::new(address);
    o.topics.clone_from(&f.topics);
    o.queue_len = f.queue;
    o.client_backlog = f.client_backlog;
    o.name = format!("pipebot {}", config.robot_id());
    Ok(o)
}

/// Logs the counts of every served topic and their sum.
fn log_stats(stats: &Stats) {
    for t in &stats.topics {
        tracing::info!(
            topic = t.topic,
            served = t.served,
            queue_full = t.queue_full,
            seq_gaps = t.seq_gaps,
            "foxglove served"
        );
    }
    tracing::info!(
        served = stats.served(),
        dropped = stats.dropped(),
        "foxglove: stopped"
    );
}

/// The daemon's live view: polls the topics every [`POLL`], serves them until shutdown.
pub struct FoxgloveComponent;

impl Component for FoxgloveComponent {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let opts = options(ctx.config()).map_err(|e| anyhow::anyhow!(e))?;
        let mut server =
            FoxgloveServer::start(ctx.bus(), opts).map_err(|e| anyhow::anyhow!("foxglove: {e}"))?;
        let addr = server.local_addr();
        tracing::info!(
            address = %addr,
            topics = server.topics().len(),
            "foxglove: serving at ws://{addr}"
        );
        let mut failure = None;
        let mut last_report = std::time::Instant::now();
        let mut dropped = 0;
        let mut clients = 0;
        while !ctx.should_stop() {
            if let Err(e) = server.poll() {
                failure = Some(e);
                break;
            }
            ctx.tick(ComponentState::Running);
            if last_report.elapsed() >= REPORT_EVERY {
                last_report = std::time::Instant::now();
                let s = server.stats();
                if s.clients != clients {
                    clients = s.clients;
                    tracing::info!(clients, "foxglove: clients connected");
                }
                if s.dropped() != dropped {
                    dropped = s.dropped();
                    let queue_full: u64 = s.topics.iter().map(|t| t.queue_full).sum();
                    let seq_gaps: u64 = s.topics.iter().map(|t| t.seq_gaps).sum();
                    tracing::warn!(
                        dropped,
                        queue_full,
                        seq_gaps,
                        "foxglove: samples dropped (the server fell behind)"
                    );
                }
            }
            std::thread::sleep(POLL);
        }
        if failure.is_none()
            && let Err(e) = server.poll()
        {
            failure = Some(e);
        }
        log_stats(&server.finish());
        match failure {
            Some(e) => Err(anyhow::anyhow!("foxglove: {e}")),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_follow_the_config() {
        let mut c = Config::default();
        c.foxglove.address = "[::1]:9000".into();
        c.foxglove.queue = 7;
        c.foxglove.client_backlog = 64;
        c.foxglove.topics = vec!["pipebot/safety".into()];
        let o = options(&c).unwrap();
        assert_eq!(o.address, "[::1]:9000".parse().unwrap());
        assert_eq!((o.queue_len, o.client_backlog), (7, 64));
        assert_eq!(o.topics, vec!["pipebot/safety".to_owned()]);
        c.foxglove.topics = vec!["pipebot/nope".into()];
        let e = check_config(&c).unwrap_err();
        assert!(e.starts_with("foxglove.topics[0]: unknown topic"), "{e}");
    }
}
