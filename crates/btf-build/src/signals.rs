//! SIGINT and SIGTERM: a stopped `btf` removes what it had not finished writing (the bucket
//! file of resampling can be hundreds of GB at lab scale, the partial store as large) and
//! says what it removed, instead of leaving it for a rerun to find. A `btf build` passes
//! the signal on to the stage it runs as a child and waits for it to clean up too.

use std::io::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

/// The variable in a stage process's environment that names the `btf build` that runs it
/// (its PID): the stage then ends with the build ([`die_with_build`]).
pub const BUILD_PID: &str = "BTF_BUILD_PID";

/// The stage processes `btf build` runs now, by PID.
static CHILDREN: Mutex<Vec<u32>> = Mutex::new(Vec::new());

/// The signal being handled (0: none): from then on the handler decides how the process
/// ends, and a stage started meanwhile gets the signal at once.
static STOPPING: AtomicI32 = AtomicI32::new(0);

/// Whether a signal is being handled. The main thread, done with its work (which usually
/// failed because its stage was stopped), then waits for the handler to exit the process
/// with the signal's status instead of reporting that failure.
pub fn stopping() -> bool {
    STOPPING.load(Ordering::SeqCst) != 0
}

fn pass_on(pid: u32, sig: i32) {
    let signal = if sig == signal_hook::consts::SIGINT {
        rustix::process::Signal::INT
    } else {
        rustix::process::Signal::TERM
    };
    if let Some(pid) = rustix::process::Pid::from_raw(pid as i32) {
        let _ = rustix::process::kill_process(pid, signal);
    }
}

fn children() -> std::sync::MutexGuard<'static, Vec<u32>> {
    CHILDREN.lock().unwrap_or_else(|e| e.into_inner())
}

/// Notes a child process that a signal must be passed on to.
pub fn track_child(pid: u32) {
    let mut list = children();
    list.push(pid);
    let sig = STOPPING.load(Ordering::SeqCst);
    if sig != 0 {
        pass_on(pid, sig);
    }
}

/// Forgets a child process once it has been waited for.
pub fn untrack_child(pid: u32) {
    children().retain(|&p| p != pid);
}

/// In a stage process of `btf build` ([`BUILD_PID`] set), asks the kernel for a SIGTERM when
/// the build ends, however it ends (`kill -9` included), so the stage cleans up and exits
/// instead of running on unwatched; and exits at once if the build has already ended. Call
/// it after [`install`], so that the SIGTERM removes what the stage had not finished.
pub fn die_with_build() {
    let Some(build) = std::env::var(BUILD_PID)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    else {
        return;
    };
    // Linux only; where it fails the stage runs on as before, which is no worse.
    let _ = rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM));
    // The build may have ended before the request was made: then no signal will come.
    if rustix::process::getppid().map(|p| p.as_raw_nonzero().get()) != Some(build) {
        let _ = writeln!(
            std::io::stderr(),
            "btf: the build that started this stage (PID {build}) has ended; stopping"
        );
        std::process::exit(128 + signal_hook::consts::SIGTERM);
    }
}

/// Starts the thread that handles SIGINT and SIGTERM for the whole process. Without it the
/// default action (exit at once) applies, as before.
pub fn install() {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) else {
        return;
    };
    let spawned = std::thread::Builder::new()
        .name("btf-signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                stop(sig);
            }
        });
    // Without the thread the default action applies, which is no worse than before.
    drop(spawned);
}

/// Passes `sig` on to the children, waits (a bounded time) for them to exit, removes this
/// process's unfinished files, reports them and exits with 128 + the signal's number.
fn stop(sig: i32) -> ! {
    let name = if sig == signal_hook::consts::SIGINT {
        "SIGINT"
    } else {
        "SIGTERM"
    };
    let pids = {
        let list = children();
        STOPPING.store(sig, Ordering::SeqCst);
        list.clone()
    };
    for &pid in &pids {
        pass_on(pid, sig);
    }
    // The thread that waits on each child forgets it once it has exited.
    let waited = Instant::now();
    while !children().is_empty() && waited.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let removed = btf_core::io::abandon_live_temporaries();
    let mut report = format!("btf: stopped by {name}");
    if !pids.is_empty() {
        report += &format!(" (passed on to {} stage process(es))", pids.len());
    }
    if removed.is_empty() {
        report += "; no unfinished file of this process was left to remove";
    } else {
        report += "; removed the unfinished files:";
        for (path, len) in &removed {
            report += &format!("\n  {} ({:.1} MB)", path.display(), *len as f64 / 1e6);
        }
    }
    // Not `eprintln!`: the build that reads this stage's stderr may be gone (it was killed,
    // hence the signal), and a failed print must not panic here, where the unfinished files'
    // list is held until exit.
    let _ = writeln!(std::io::stderr(), "{report}");
    std::process::exit(128 + sig);
}
