//! Stop signals: while a [`StopGuard`] is alive, SIGINT and SIGTERM set a process-wide flag instead of
//! terminating the process, so a long job (training) can finish its step, save and exit cleanly; a
//! second signal while the first is pending terminates at once by the default action.
//!
//! The first guard installs the handlers and remembers the ones it replaced; the last guard dropped
//! puts those back and clears the flag, so nested or concurrent guards share one installation. The
//! handler only swaps an atomic (and, on the second signal, resets the default action and re-raises:
//! both async-signal-safe). Unix only; elsewhere a guard never reports a signal.

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::Mutex;

/// A signal a [`StopGuard`] catches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopSignal {
    Interrupt,
    Terminate,
}

impl StopSignal {
    const ALL: [StopSignal; 2] = [StopSignal::Interrupt, StopSignal::Terminate];

    /// The POSIX numbers, the same on Linux and macOS.
    fn number(self) -> i32 {
        match self {
            StopSignal::Interrupt => 2,
            StopSignal::Terminate => 15,
        }
    }

    fn from_number(number: i32) -> Option<StopSignal> {
        StopSignal::ALL.into_iter().find(|s| s.number() == number)
    }

    pub fn name(self) -> &'static str {
        match self {
            StopSignal::Interrupt => "SIGINT",
            StopSignal::Terminate => "SIGTERM",
        }
    }
}

/// The number of the first signal caught since the handlers were installed (0: none).
static RECEIVED: AtomicI32 = AtomicI32::new(0);

struct Installation {
    guards: usize,
    previous: [sys::Handler; 2],
}

static INSTALLATION: Mutex<Installation> =
    Mutex::new(Installation { guards: 0, previous: [sys::DEFAULT; 2] });

/// Catches SIGINT and SIGTERM while alive (see the module doc).
#[derive(Debug)]
pub struct StopGuard {
    _installed: (),
}

impl StopGuard {
    pub fn install() -> StopGuard {
        let mut installation = INSTALLATION.lock().unwrap_or_else(|e| e.into_inner());
        if installation.guards == 0 {
            RECEIVED.store(0, Ordering::SeqCst);
            for (slot, signal) in installation.previous.iter_mut().zip(StopSignal::ALL) {
                *slot = sys::catch(signal.number());
            }
        }
        installation.guards += 1;
        StopGuard { _installed: () }
    }

    /// The first signal caught since the handlers were installed, if any.
    pub fn received(&self) -> Option<StopSignal> {
        StopSignal::from_number(RECEIVED.load(Ordering::SeqCst))
    }
}

impl Drop for StopGuard {
    fn drop(&mut self) {
        let mut installation = INSTALLATION.lock().unwrap_or_else(|e| e.into_inner());
        installation.guards -= 1;
        if installation.guards == 0 {
            for (&previous, signal) in installation.previous.iter().zip(StopSignal::ALL) {
                sys::restore(signal.number(), previous);
            }
            RECEIVED.store(0, Ordering::SeqCst);
        }
    }
}

/// Sends `signal` to the calling thread of this process, as `raise(3)` (tests of the handling); without
/// a live guard the default action terminates the process.
pub fn raise(signal: StopSignal) {
    sys::raise_signal(signal.number());
}

#[cfg(unix)]
mod sys {
    use std::os::raw::c_int;
    use std::sync::atomic::Ordering;

    /// `sighandler_t`: a function pointer or one of the special values, pointer-sized on every Unix.
    pub type Handler = usize;
    pub const DEFAULT: Handler = 0;
    const ERROR: Handler = usize::MAX;

    extern "C" {
        fn signal(signum: c_int, handler: Handler) -> Handler;
        fn raise(sig: c_int) -> c_int;
    }

    extern "C" fn on_stop(sig: c_int) {
        if super::RECEIVED.swap(sig, Ordering::SeqCst) != 0 {
            // SAFETY: `signal` and `raise` are async-signal-safe; the re-raised signal stays blocked
            // until this handler returns, then takes the default action.
            unsafe {
                signal(sig, DEFAULT);
                raise(sig);
            }
        }
    }

    /// Installs the stop handler for `sig`; returns the handler it replaced.
    pub fn catch(sig: c_int) -> Handler {
        let handler: extern "C" fn(c_int) = on_stop;
        // SAFETY: installs a handler that only touches an atomic (see `on_stop`).
        let previous = unsafe { signal(sig, handler as Handler) };
        if previous == ERROR {
            DEFAULT
        } else {
            previous
        }
    }

    pub fn restore(sig: c_int, previous: Handler) {
        // SAFETY: `previous` is what `signal` returned for `sig` (or the default action).
        unsafe { signal(sig, previous) };
    }

    pub fn raise_signal(sig: c_int) {
        // SAFETY: raising a signal has no memory-safety preconditions.
        unsafe { raise(sig) };
    }
}

#[cfg(not(unix))]
mod sys {
    pub type Handler = usize;
    pub const DEFAULT: Handler = 0;

    pub fn catch(_sig: i32) -> Handler {
        DEFAULT
    }

    pub fn restore(_sig: i32, _previous: Handler) {}

    pub fn raise_signal(_sig: i32) {}
}
