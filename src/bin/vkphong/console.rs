//! Output that never panics, and clean-up on SIGINT, SIGTERM and SIGHUP.

use std::fmt::Arguments;
use std::io::Write as _;

/// Writes to stdout. If that fails (a full disk, a pipe closed by its reader), the command cannot
/// report its results: it says so on stderr, removes its unfinished temporary files and exits 1.
pub(crate) fn out(args: Arguments<'_>) {
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        err(format_args!("vkphong: error: writing to standard output: {e}\n"));
        vkphong::io::remove_temporaries();
        std::process::exit(1);
    }
}

/// Writes to stderr, best effort: there is nowhere left to report a failure.
pub(crate) fn err(args: Arguments<'_>) {
    let _ = std::io::stderr().lock().write_fmt(args);
}

/// Blocks SIGINT, SIGTERM and SIGHUP in this thread, and so in every thread started after it (the
/// Vulkan driver's too), and waits for them on a thread of its own: there an interrupted command
/// removes the temporary files of the writes it had not finished (`vkphong::io::remove_temporaries`),
/// so no hidden half-written file is left, and exits with 128 + the signal, as a shell reports it. Called
/// first thing in `main`, before any other thread exists. (SIGKILL cannot be caught.)
pub(crate) fn clean_up_on_signals() {
    // SAFETY: a zeroed sigset_t is a valid argument for sigemptyset, which initialises it.
    let mut set: libc::sigset_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a live sigset_t.
    unsafe { libc::sigemptyset(&mut set) };
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: `set` was initialised by sigemptyset; the signals are valid.
        unsafe { libc::sigaddset(&mut set, sig) };
    }
    // SAFETY: `set` is initialised; a null old set is allowed.
    if unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) } != 0 {
        return; // signals keep their default action: still correct, only without the clean-up
    }
    let spawned = std::thread::Builder::new().name("vkphong signals".into()).spawn(move || loop {
        let mut sig: libc::c_int = 0;
        // SAFETY: `set` holds the signals blocked in every thread, `sig` is a live c_int.
        if unsafe { libc::sigwait(&set, &mut sig) } == 0 {
            vkphong::io::remove_temporaries();
            err(format_args!("vkphong: interrupted (signal {sig}); unfinished outputs removed\n"));
            std::process::exit(128 + sig);
        }
    });
    if spawned.is_err() {
        // No thread to take them: let the signals act as usual again.
        // SAFETY: as above.
        unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) };
    }
}
