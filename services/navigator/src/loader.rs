//! Route loading off the navigation thread: a `mission start` names a file that may be huge,
//! a FIFO, or on a slow disk, and the thread that steps the mission must not wait for it (a
//! 43 MB map once held it for seconds and the watchdog braked; a FIFO held it for good).
//!
//! A [`RouteLoader`] owns one helper thread. It takes one job at a time and hands the result
//! back through a channel the owner polls without blocking: [`RouteLoader::check`] reads the
//! file within the route crate's limits ([`RouteMap::load`]), parses it and checks it against
//! the robot; [`RouteLoader::prepare`] builds whatever the owner needs per route (the daemon:
//! the localizer's particle filter and range table, seconds for a long route). Whether a
//! checked route is taken is the owner's decision, made on its own thread.
//!
//! The thread is not joined on drop: it may be stuck in a read from a hung file system, and
//! the navigation component must still be able to stop or restart. It ends once its current
//! job is done and it finds the channel closed.

use std::path::Path;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, Sender, TryRecvError};
use pipebot_config::RobotConfig;
use pipebot_route::RouteMap;

use crate::check_route;

/// What the owner builds per route on the loader's thread.
pub type Prepare<P> = Box<dyn FnMut(&RouteMap) -> P + Send>;

enum Job {
    Check { path: String },
    Prepare { route: Box<RouteMap> },
}

/// A result from the loader's thread.
#[derive(Debug)]
pub enum Loaded<P> {
    /// The file was read, parsed and checked against the robot: the route, or the one-line
    /// reason it is refused ("route map: …" naming the file and the limit, or the robot check).
    Checked {
        /// The file, as it was given.
        path: String,
        /// The route, or why not.
        result: Result<Box<RouteMap>, String>,
        /// How long the loader took.
        took: Duration,
    },
    /// The route handed to [`RouteLoader::prepare`], with what was built for it.
    Prepared {
        /// The route.
        route: Box<RouteMap>,
        /// What the owner's `prepare` built.
        prepared: P,
        /// How long the loader took.
        took: Duration,
    },
}

/// The loader thread and its channels; see the module docs.
pub struct RouteLoader<P: Send + 'static> {
    jobs: Option<Sender<Job>>,
    results: Receiver<Loaded<P>>,
    busy: bool,
    _thread: JoinHandle<()>,
}

impl<P: Send + 'static> std::fmt::Debug for RouteLoader<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RouteLoader")
            .field("busy", &self.busy)
            .finish()
    }
}

/// The loader thread refused to start (the system is out of threads); the error names it.
#[derive(Debug, thiserror::Error)]
#[error("cannot start the route-loader thread: {0}")]
pub struct SpawnError(#[from] std::io::Error);

impl<P: Send + 'static> RouteLoader<P> {
    /// Starts the loader thread (`route-loader`), checking routes against `robot` and building
    /// `prepare` per taken route.
    pub fn spawn(robot: &RobotConfig, mut prepare: Prepare<P>) -> Result<Self, SpawnError> {
        // One job at a time: the owner sends the next only after the last result.
        let (job_tx, job_rx) = channel::bounded::<Job>(1);
        let (result_tx, result_rx) = channel::bounded::<Loaded<P>>(1);
        let robot = robot.clone();
        let thread = std::thread::Builder::new()
            .name("route-loader".to_owned())
            .spawn(move || {
                // A SCHED_FIFO navigation thread passes on normal scheduling to this one
                // (SCHED_RESET_ON_FORK): parsing never competes with the real-time threads.
                while let Ok(job) = job_rx.recv() {
                    let t0 = Instant::now();
                    let out = match job {
                        Job::Check { path } => {
                            let result = check_file(&robot, &path);
                            Loaded::Checked {
                                path,
                                result,
                                took: t0.elapsed(),
                            }
                        }
                        Job::Prepare { route } => {
                            let prepared = prepare(&route);
                            Loaded::Prepared {
                                route,
                                prepared,
                                took: t0.elapsed(),
                            }
                        }
                    };
                    if result_tx.send(out).is_err() {
                        return; // the owner is gone
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(job_tx),
            results: result_rx,
            busy: false,
            _thread: thread,
        })
    }

    /// Whether a job is under way (its result not yet taken by [`RouteLoader::try_take`]).
    pub fn busy(&self) -> bool {
        self.busy
    }

    /// Reads, parses and checks the route map at `path` on the loader's thread; false (and
    /// nothing sent) while a job is under way or the thread has ended.
    pub fn check(&mut self, path: &str) -> bool {
        self.send(Job::Check {
            path: path.to_owned(),
        })
    }

    /// Builds the owner's per-route data for `route` on the loader's thread; gives the route
    /// back while a job is under way or the thread has ended.
    pub fn prepare(&mut self, route: Box<RouteMap>) -> Result<(), Box<RouteMap>> {
        if self.busy {
            return Err(route);
        }
        let Some(jobs) = &self.jobs else {
            return Err(route);
        };
        match jobs.try_send(Job::Prepare { route }) {
            Ok(()) => {
                self.busy = true;
                Ok(())
            }
            Err(e) => match e.into_inner() {
                Job::Prepare { route } => Err(route),
                Job::Check { .. } => unreachable!("sent a prepare job"),
            },
        }
    }

    fn send(&mut self, job: Job) -> bool {
        if self.busy {
            return false;
        }
        let Some(jobs) = &self.jobs else {
            return false;
        };
        let sent = jobs.try_send(job).is_ok();
        self.busy |= sent;
        sent
    }

    /// The result of the job under way, if it is done; never blocks. `Err` once the thread
    /// has ended (it panicked in the owner's `prepare`).
    pub fn try_take(&mut self) -> Result<Option<Loaded<P>>, LoaderGone> {
        match self.results.try_recv() {
            Ok(r) => {
                self.busy = false;
                Ok(Some(r))
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => {
                self.busy = false;
                self.jobs = None;
                Err(LoaderGone)
            }
        }
    }
}

/// The loader's thread has ended (a panic in the owner's `prepare`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the route-loader thread has ended")]
pub struct LoaderGone;

/// The route map at `path`, read within the limits, parsed and checked against `robot`; or
/// the refusal's one line: for the file, `route map` and the route crate's error without the
/// path (`route map:12:1: segment[3]…`, `route map: route map too large: …`), which the
/// client, knowing the path, puts back (a reply carries 104 bytes, a path up to 240).
fn check_file(robot: &RobotConfig, path: &str) -> Result<Box<RouteMap>, String> {
    let route =
        RouteMap::load(Path::new(path)).map_err(|e| format!("route map{}", e.without_origin()))?;
    check_route(robot, &route).map_err(|e| e.to_string())?;
    Ok(Box::new(route))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wait(loader: &mut RouteLoader<usize>) -> Loaded<usize> {
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(r) = loader.try_take().unwrap() {
                return r;
            }
            assert!(Instant::now() < until, "no result from the loader");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn default_route_path() -> String {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/routes/default.toml"
        )
        .to_owned()
    }

    #[test]
    fn checks_then_prepares_one_job_at_a_time() {
        let robot = RobotConfig::default();
        let mut loader =
            RouteLoader::spawn(&robot, Box::new(|r: &RouteMap| r.segments().len())).unwrap();
        assert!(loader.check(&default_route_path()));
        assert!(loader.busy());
        // A second job while one is under way is not taken.
        assert!(!loader.check(&default_route_path()));
        let Loaded::Checked { result, .. } = wait(&mut loader) else {
            panic!("not a check result");
        };
        let route = result.unwrap();
        assert!(!loader.busy());
        loader.prepare(route).unwrap();
        let Loaded::Prepared {
            route, prepared, ..
        } = wait(&mut loader)
        else {
            panic!("not a prepare result");
        };
        assert_eq!(prepared, route.segments().len());
        assert_eq!(prepared, 11);
    }

    #[test]
    fn a_fifo_is_refused_on_the_loader_thread_with_the_route_crates_reason() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("route.toml");
        assert!(
            std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        let mut loader = RouteLoader::spawn(&RobotConfig::default(), Box::new(|_| 0)).unwrap();
        assert!(loader.check(fifo.to_str().unwrap()));
        let Loaded::Checked { result, path, .. } = wait(&mut loader) else {
            panic!("not a check result");
        };
        assert_eq!(path, fifo.to_str().unwrap());
        assert_eq!(
            result.unwrap_err(),
            "route map: cannot read route map: it is a FIFO, not a regular file"
        );
    }

    #[test]
    fn a_route_that_does_not_fit_the_robot_is_refused_by_the_check() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wide.toml");
        // 20 in is in the format's range; a robot whose arms reach 16 in does not fit it.
        std::fs::write(
            &path,
            "name = \"wide\"\ndiameter_in = 20\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n",
        )
        .unwrap();
        let robot = RobotConfig {
            max_pipe_diameter_m: 0.4064,
            ..RobotConfig::default()
        };
        let mut loader = RouteLoader::spawn(&robot, Box::new(|_| 0)).unwrap();
        assert!(loader.check(path.to_str().unwrap()));
        let Loaded::Checked { result, .. } = wait(&mut loader) else {
            panic!("not a check result");
        };
        let err = result.unwrap_err();
        assert!(err.starts_with("route does not fit the robot"), "{err}");
    }

    #[test]
    fn a_panic_in_prepare_ends_the_loader_visibly() {
        let mut loader = RouteLoader::spawn(
            &RobotConfig::default(),
            Box::new(|_: &RouteMap| -> usize { panic!("prepare failed") }),
        )
        .unwrap();
        assert!(loader.check(&default_route_path()));
        let Loaded::Checked { result, .. } = wait(&mut loader) else {
            panic!("not a check result");
        };
        loader.prepare(result.unwrap()).unwrap();
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            match loader.try_take() {
                Err(LoaderGone) => break,
                Ok(Some(_)) => panic!("a result from a panicked prepare"),
                Ok(None) => {}
            }
            assert!(Instant::now() < until);
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(!loader.check(&default_route_path()));
    }
}
