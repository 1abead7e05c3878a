//! Data cache sizes of the running core, read once from CPUID (AMD: leaf 0x8000001D, Intel: leaf 4, the
//! same register layout), for cache blocking that follows the CPU at hand. `None` where the CPU or a
//! hypervisor does not report a level.

use std::sync::OnceLock;

/// Per-core data (or unified) cache sizes in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct CacheSizes {
    pub l1d: Option<usize>,
    pub l2: Option<usize>,
    pub l3: Option<usize>,
}

/// The sizes of this CPU, detected on first use.
pub fn detected() -> CacheSizes {
    static SIZES: OnceLock<CacheSizes> = OnceLock::new();
    *SIZES.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> CacheSizes {
    use std::arch::x86_64::{__cpuid, __cpuid_count, CpuidResult};
    // SAFETY: CPUID exists on every x86-64 CPU; reading a leaf has no side effects.
    #[allow(unused_unsafe)]
    let cpuid = |leaf: u32, sub: u32| -> CpuidResult { unsafe { __cpuid_count(leaf, sub) } };
    #[allow(unused_unsafe)]
    let vendor = unsafe { __cpuid(0) };
    let amd = (vendor.ebx, vendor.edx, vendor.ecx) == (0x6874_7541, 0x6974_6e65, 0x444d_4163);
    let leaf = if amd { 0x8000_001d } else { 4 };
    let highest = cpuid(leaf & 0x8000_0000, 0).eax;
    let mut sizes = CacheSizes::default();
    if highest < leaf {
        return sizes;
    }
    for sub in 0..16 {
        let r = cpuid(leaf, sub);
        let kind = r.eax & 0x1f;
        if kind == 0 {
            break;
        }
        // Data (1) or unified (3) caches only.
        if kind == 2 {
            continue;
        }
        let ways = (r.ebx >> 22) as usize + 1;
        let partitions = ((r.ebx >> 12) & 0x3ff) as usize + 1;
        let line = (r.ebx & 0xfff) as usize + 1;
        let size = ways * partitions * line * (r.ecx as usize + 1);
        match (r.eax >> 5) & 0x7 {
            1 => sizes.l1d = Some(size),
            2 => sizes.l2 = Some(size),
            3 => sizes.l3 = Some(size),
            _ => {}
        }
    }
    sizes
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> CacheSizes {
    CacheSizes::default()
}
