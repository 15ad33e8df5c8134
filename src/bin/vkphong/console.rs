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

/// Takes over SIGINT, SIGTERM and SIGHUP (those not ignored: `nohup`'s SIGHUP and a background job's
/// SIGINT stay ignored): blocks them in this thread, and so in every thread started after it (the
/// Vulkan driver's too), and waits for them on a thread of its own. There an interrupted command
/// removes the temporary files of the writes it had not finished (`vkphong::io::remove_temporaries`),
/// so no hidden half-written file is left, and then dies by the signal itself (default action, raised
/// again), as a shell expects of a program it interrupts. Called first thing in `main`, before any other
/// thread exists. (SIGKILL cannot be caught.)
pub(crate) fn clean_up_on_signals() {
    // SAFETY: a zeroed sigset_t is a valid argument for sigemptyset, which initialises it.
    let mut set: libc::sigset_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a live sigset_t.
    unsafe { libc::sigemptyset(&mut set) };
    let mut any = false;
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction is a valid buffer for the query below to fill.
        let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
        // SAFETY: a query only (null new action) of a valid signal into a live buffer.
        let queried = unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) } == 0;
        if queried && old.sa_sigaction == libc::SIG_IGN {
            continue; // ignored by whoever started us: keep it so
        }
        // SAFETY: `set` was initialised by sigemptyset; the signal is valid.
        unsafe { libc::sigaddset(&mut set, sig) };
        any = true;
    }
    if !any {
        return;
    }
    // SAFETY: `set` is initialised; a null old set is allowed.
    if unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) } != 0 {
        return; // signals keep their default action: still correct, only without the clean-up
    }
    let spawned = std::thread::Builder::new().name("vkphong signals".into()).spawn(move || loop {
        let mut sig: libc::c_int = 0;
        // SAFETY: `set` holds the signals blocked in every thread, `sig` is a live c_int.
        if unsafe { libc::sigwait(&set, &mut sig) } != 0 {
            continue;
        }
        // Removes the temporary files and ends the process while holding the registry's lock, so
        // that the main thread cannot notice the removal and exit its own way first.
        vkphong::io::remove_temporaries_then(|| die_by(sig));
    });
    if spawned.is_err() {
        // No thread to take them: let the signals act as usual again.
        // SAFETY: as above.
        unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) };
    }
}

/// Says why on stderr, if that cannot block, and ends the process by `sig`'s default action.
fn die_by(sig: libc::c_int) {
    // Straight to fd 2, not through std's stderr lock (the main thread may hold it, stuck on a paused
    // terminal or a full pipe), and only if fd 2 can take it now: a blocked write would keep the
    // process alive.
    let mut pfd = libc::pollfd { fd: 2, events: libc::POLLOUT, revents: 0 };
    // SAFETY: one live pollfd, no waiting.
    let ready = unsafe { libc::poll(&mut pfd, 1, 0) } == 1 && pfd.revents & libc::POLLOUT != 0;
    if ready {
        let msg = b"vkphong: interrupted; unfinished outputs removed\n";
        // SAFETY: fd 2 and a live buffer of the given length (below PIPE_BUF); a failed write is
        // harmless.
        let _ = unsafe { libc::write(2, msg.as_ptr().cast(), msg.len()) };
    }
    // SAFETY: resetting a valid signal's disposition to the default.
    unsafe { libc::signal(sig, libc::SIG_DFL) };
    // SAFETY: a zeroed sigset_t is a valid argument for sigemptyset.
    let mut one: libc::sigset_t = unsafe { std::mem::zeroed() };
    // SAFETY: `one` is a live sigset_t.
    unsafe { libc::sigemptyset(&mut one) };
    // SAFETY: `one` is initialised; the signal is valid.
    unsafe { libc::sigaddset(&mut one, sig) };
    // SAFETY: unblocking it in this thread only.
    unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &one, std::ptr::null_mut()) };
    // SAFETY: raising a valid signal in this thread, where it is unblocked: its default action ends
    // the process.
    unsafe { libc::raise(sig) };
    // SAFETY: not reached; should it be, end without running atexit handlers.
    unsafe { libc::_exit(128 + sig) };
}
