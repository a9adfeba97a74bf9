//! Child processes of a distributed run: the parent's [`Children`], which never leaves one
//! behind, and the child's [`ParentWatch`], which tells it when its parent is gone.
//!
//! No orphan, ever: a parent reaps its children with a bounded wait and kills whatever is
//! left, also when it returns early with an error (on drop); a child whose parent died
//! (killed, crashed: no drop ran) sees it through [`ParentWatch::parent_alive`] and exits.

use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// What went wrong with a child process.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The child could not be started.
    #[error("process: cannot start `{name}` ({program}): {reason}")]
    Spawn {
        /// The child's name.
        name: String,
        /// The program it was to run.
        program: String,
        /// Why.
        reason: String,
    },
    /// No child of that name is running.
    #[error("process: no running child named `{name}`")]
    Unknown {
        /// The name asked for.
        name: String,
    },
    /// Asking the system about the child failed.
    #[error("process: cannot wait for `{name}`: {reason}")]
    Wait {
        /// The child's name.
        name: String,
        /// Why.
        reason: String,
    },
}

/// How a child ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChildExit {
    /// The name it was spawned with.
    pub name: String,
    /// Its exit status (a killed child's shows the signal).
    pub status: ExitStatus,
    /// Whether it was killed ([`Children::wait_all`]'s timeout, [`Children::kill`]) rather
    /// than exiting by itself.
    pub killed: bool,
}

/// The named child processes of a parent: each is reaped by [`Children::wait_all`] or
/// [`Children::kill`], and those still running when `Children` is dropped are killed and
/// reaped then.
///
/// # Example
/// ```
/// use std::process::Command;
/// use std::time::Duration;
/// use scenarios::Children;
///
/// let mut children = Children::new();
/// children.spawn("quick", &mut Command::new("true"))?;
/// children.spawn("stuck", Command::new("sleep").arg("30"))?;
/// let exits = children.wait_all(Duration::from_millis(200))?;
/// assert_eq!((exits[0].status.success(), exits[0].killed), (true, false));
/// assert!(exits[1].killed);
/// # Ok::<(), scenarios::ProcessError>(())
/// ```
#[derive(Debug, Default)]
pub struct Children {
    running: Vec<(String, Child)>,
}

/// How often a wait polls the children.
const POLL: Duration = Duration::from_millis(5);

impl Children {
    /// No child yet.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts `command` as the child `name`; returns its process id.
    ///
    /// # Errors
    /// [`ProcessError::Spawn`] naming the child and its program.
    pub fn spawn(&mut self, name: &str, command: &mut Command) -> Result<u32, ProcessError> {
        let child = command.spawn().map_err(|error| ProcessError::Spawn {
            name: name.to_owned(),
            program: command.get_program().to_string_lossy().into_owned(),
            reason: error.to_string(),
        })?;
        let pid = child.id();
        self.running.push((name.to_owned(), child));
        Ok(pid)
    }

    /// The names and process ids of the children not reaped yet, in spawn order.
    #[must_use]
    pub fn running(&self) -> Vec<(&str, u32)> {
        self.running
            .iter()
            .map(|(name, child)| (name.as_str(), child.id()))
            .collect()
    }

    /// Reaps the children that have exited by now, without waiting.
    ///
    /// # Errors
    /// [`ProcessError::Wait`]; the children not reaped stay (and are killed on drop).
    pub fn try_reap(&mut self) -> Result<Vec<ChildExit>, ProcessError> {
        let mut exits = Vec::new();
        let mut index = 0;
        while index < self.running.len() {
            let (name, child) = &mut self.running[index];
            match child.try_wait() {
                Ok(Some(status)) => {
                    exits.push(ChildExit {
                        name: name.clone(),
                        status,
                        killed: false,
                    });
                    self.running.remove(index);
                }
                Ok(None) => index += 1,
                Err(error) => {
                    return Err(ProcessError::Wait {
                        name: name.clone(),
                        reason: error.to_string(),
                    });
                }
            }
        }
        Ok(exits)
    }

    /// Waits at most `timeout` for every child to exit, then kills and reaps the rest; each
    /// child's exit, in spawn order.
    ///
    /// # Errors
    /// [`ProcessError::Wait`]; the children not reaped stay (and are killed on drop).
    pub fn wait_all(&mut self, timeout: Duration) -> Result<Vec<ChildExit>, ProcessError> {
        let order: Vec<String> = self.running.iter().map(|(name, _)| name.clone()).collect();
        let deadline = Instant::now() + timeout;
        let mut exits = self.try_reap()?;
        while !self.running.is_empty() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            std::thread::sleep(POLL.min(deadline - now));
            exits.extend(self.try_reap()?);
        }
        while let Some((name, _)) = self.running.first() {
            let name = name.clone();
            exits.push(self.kill_at(0, &name)?);
        }
        exits.sort_by_key(|exit| order.iter().position(|name| *name == exit.name));
        Ok(exits)
    }

    /// Kills the child `name` and reaps it (a fault injected into a run, a restart).
    ///
    /// # Errors
    /// [`ProcessError::Unknown`] when no such child runs, [`ProcessError::Wait`].
    pub fn kill(&mut self, name: &str) -> Result<ChildExit, ProcessError> {
        let index = self
            .running
            .iter()
            .position(|(running, _)| running == name)
            .ok_or_else(|| ProcessError::Unknown {
                name: name.to_owned(),
            })?;
        self.kill_at(index, name)
    }

    fn kill_at(&mut self, index: usize, name: &str) -> Result<ChildExit, ProcessError> {
        let wait_error = |error: std::io::Error| ProcessError::Wait {
            name: name.to_owned(),
            reason: error.to_string(),
        };
        let child = &mut self.running[index].1;
        // It may have exited by itself since: then it is only reaped.
        let killed = match child.try_wait().map_err(wait_error)? {
            Some(_) => false,
            None => {
                child.kill().map_err(wait_error)?;
                true
            }
        };
        let status = child.wait().map_err(wait_error)?;
        self.running.remove(index);
        Ok(ChildExit {
            name: name.to_owned(),
            status,
            killed,
        })
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, child) in &mut self.running {
            // Errors here mean the child is already gone; nothing is left to do about it.
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// A child's watch on the parent that started it: built from the parent's process id, given
/// on the child's command line (so a parent that died before the child looked is noticed
/// too); the parent is alive while it is still the child's parent (a dead parent's children
/// are adopted by another process).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParentWatch {
    parent_pid: u32,
}

impl ParentWatch {
    /// Watches the parent with process id `parent_pid`.
    #[must_use]
    pub fn new(parent_pid: u32) -> Self {
        Self { parent_pid }
    }

    /// The watched parent's process id.
    #[must_use]
    pub fn parent_pid(&self) -> u32 {
        self.parent_pid
    }

    /// Whether the watched parent is still this process's parent.
    #[must_use]
    pub fn parent_alive(&self) -> bool {
        std::os::unix::process::parent_id() == self.parent_pid
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;
    use std::path::{Path, PathBuf};

    /// The bound on every wait: generous for a loaded machine, never reached when working.
    const BOUND: Duration = Duration::from_secs(30);

    const SIGKILL: i32 = 9;

    /// Whether a process with this id exists and is not a zombie.
    fn running(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
            !stat
                .rsplit(')')
                .next()
                .unwrap_or("")
                .trim()
                .starts_with('Z')
        })
    }

    fn sleeper() -> Command {
        let mut command = Command::new("sleep");
        command.arg("30");
        command
    }

    #[test]
    fn a_child_is_killed_and_reaped_on_drop() {
        let pid = {
            let mut children = Children::new();
            let pid = children.spawn("sleeper", &mut sleeper()).unwrap();
            assert!(running(pid));
            pid
        };
        // Reaped, not only killed: no zombie either (the id is gone from /proc).
        assert!(!Path::new(&format!("/proc/{pid}")).exists());
    }

    #[test]
    fn an_early_error_return_leaves_no_child_behind() {
        fn start_roles(pids: &mut Vec<u32>) -> Result<(), ProcessError> {
            let mut children = Children::new();
            pids.push(children.spawn("sim", &mut sleeper())?);
            children.spawn("system", &mut Command::new("/nonexistent/wm-role"))?;
            unreachable!("the second spawn fails");
        }
        let mut pids = Vec::new();
        match start_roles(&mut pids) {
            Err(ProcessError::Spawn { name, program, .. }) => {
                assert_eq!(
                    (name.as_str(), program.as_str()),
                    ("system", "/nonexistent/wm-role")
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(!Path::new(&format!("/proc/{}", pids[0])).exists());
    }

    #[test]
    fn wait_all_gives_each_exit_and_kills_what_outlives_the_timeout() {
        let mut children = Children::new();
        children
            .spawn("three", Command::new("sh").args(["-c", "exit 3"]))
            .unwrap();
        children.spawn("ok", &mut Command::new("true")).unwrap();
        let exits = children.wait_all(BOUND).unwrap();
        let summary: Vec<_> = exits
            .iter()
            .map(|exit| (exit.name.as_str(), exit.status.code(), exit.killed))
            .collect();
        assert_eq!(summary, [("three", Some(3), false), ("ok", Some(0), false)]);

        let pid = children.spawn("stuck", &mut sleeper()).unwrap();
        let exits = children.wait_all(Duration::from_millis(50)).unwrap();
        assert_eq!(exits.len(), 1);
        assert_eq!(exits[0].name, "stuck");
        assert!(exits[0].killed);
        assert_eq!(exits[0].status.signal(), Some(SIGKILL));
        assert!(!Path::new(&format!("/proc/{pid}")).exists());
        assert!(children.running().is_empty());
    }

    #[test]
    fn kill_stops_one_child_and_leaves_the_others() {
        let mut children = Children::new();
        let a = children.spawn("system:a", &mut sleeper()).unwrap();
        let b = children.spawn("system:b", &mut sleeper()).unwrap();
        let exit = children.kill("system:b").unwrap();
        assert_eq!(
            (exit.name.as_str(), exit.killed, exit.status.signal()),
            ("system:b", true, Some(SIGKILL))
        );
        assert_eq!(children.running(), [("system:a", a)]);
        assert!(running(a) && !running(b));
        assert!(matches!(
            children.kill("system:b"),
            Err(ProcessError::Unknown { .. })
        ));
    }

    const WATCH_PID: &str = "WM_PARENT_WATCH_PID";
    const WATCH_DIR: &str = "WM_PARENT_WATCH_DIR";

    /// The process whose parent dies in `a_child_exits_by_itself_when_its_parent_dies`: that
    /// test runs this test binary again with only this function, as the grandchild of the
    /// test (the child of a shell the test then kills). It reports through files.
    #[test]
    #[ignore = "the child process of a_child_exits_by_itself_when_its_parent_dies"]
    fn helper_watches_its_parent() {
        let (Ok(pid), Ok(dir)) = (std::env::var(WATCH_PID), std::env::var(WATCH_DIR)) else {
            eprintln!("a helper: run by a_child_exits_by_itself_when_its_parent_dies");
            return;
        };
        let dir = PathBuf::from(dir);
        let watch = ParentWatch::new(pid.parse().unwrap());
        let report = |file: &str, text: &str| std::fs::write(dir.join(file), text).unwrap();
        if !watch.parent_alive() {
            report("exited", "parent already gone at start");
            return;
        }
        report("started", &std::process::id().to_string());
        let deadline = Instant::now() + BOUND;
        while Instant::now() < deadline {
            if !watch.parent_alive() {
                report("exited", "parent gone");
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        report("exited", "timed out with the parent alive");
    }

    /// Waits (bounded) for the file `name` in `dir` and reads it.
    fn wait_for_file(dir: &Path, name: &str) -> String {
        let deadline = Instant::now() + BOUND;
        loop {
            if let Ok(text) = std::fs::read_to_string(dir.join(name))
                && !text.is_empty()
            {
                return text;
            }
            assert!(Instant::now() < deadline, "no `{name}` within {BOUND:?}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn a_child_exits_by_itself_when_its_parent_dies() {
        // The test -> a shell (the parent, which then waits as `sleep`) -> this test binary
        // running only `helper_watches_its_parent` with the shell's pid (the child). Killing
        // the shell orphans the child, which must notice it through its ParentWatch.
        let dir = std::env::temp_dir().join(format!("wm-parent-watch-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let test_binary = std::env::current_exe().unwrap();
        let script = format!(
            "{WATCH_PID}=$$ \"$0\" --exact process::tests::helper_watches_its_parent \
             --ignored --nocapture >/dev/null 2>&1 & exec sleep 60"
        );
        let mut children = Children::new();
        let mut shell = Command::new("sh");
        shell
            .arg("-c")
            .arg(script)
            .arg(&test_binary)
            .env(WATCH_DIR, &dir);
        children.spawn("parent", &mut shell).unwrap();
        let child_pid: u32 = wait_for_file(&dir, "started").parse().unwrap();
        assert!(running(child_pid));
        assert!(
            !dir.join("exited").exists(),
            "the child left while its parent lived"
        );
        let parent = children.kill("parent").unwrap();
        assert!(parent.killed);
        assert_eq!(wait_for_file(&dir, "exited"), "parent gone");
        let deadline = Instant::now() + BOUND;
        while running(child_pid) {
            assert!(
                Instant::now() < deadline,
                "the orphan {child_pid} still runs"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
