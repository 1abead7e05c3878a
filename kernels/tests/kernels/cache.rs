//! Cache-size detection: the levels reported on this CPU are ordered and whole cache lines.

use rigel_kernels::cache::detected;

#[test]
fn detected_levels_grow_outwards_and_are_whole_lines() {
    let sizes = detected();
    eprintln!("detected caches: {sizes:?}");
    let levels = [sizes.l1d, sizes.l2, sizes.l3];
    for size in levels.into_iter().flatten() {
        assert!(size >= 4 << 10 && size % 64 == 0, "{sizes:?}");
    }
    let known: Vec<usize> = levels.into_iter().flatten().collect();
    assert!(known.windows(2).all(|w| w[0] < w[1]), "{sizes:?}");
    // x86-64 CPUs and hypervisors in use report L1d and L2.
    #[cfg(target_arch = "x86_64")]
    assert!(sizes.l1d.is_some() && sizes.l2.is_some(), "{sizes:?}");
}
