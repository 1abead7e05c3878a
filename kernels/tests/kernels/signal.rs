//! Stop signals: a guarded SIGTERM or SIGINT sets the flag and leaves the process running; the last
//! guard dropped clears it. (The one test of this binary that raises signals: the flag is process-wide.)

use rigel_kernels::signal::{raise, StopGuard, StopSignal};

#[test]
fn guarded_signals_set_the_flag_and_the_last_guard_clears_it() {
    let outer = StopGuard::install();
    let inner = StopGuard::install();
    assert_eq!(outer.received(), None);
    raise(StopSignal::Terminate);
    assert_eq!(inner.received(), Some(StopSignal::Terminate));
    drop(inner);
    assert_eq!(outer.received(), Some(StopSignal::Terminate), "still installed while a guard lives");
    drop(outer);

    let fresh = StopGuard::install();
    assert_eq!(fresh.received(), None, "a new installation starts clear");
    raise(StopSignal::Interrupt);
    assert_eq!(fresh.received(), Some(StopSignal::Interrupt));
    assert_eq!(StopSignal::Interrupt.name(), "SIGINT");
}
