//! Run-time instruction-set selection: detected once, cached, overridable with `RIGEL_ISA`.

use std::sync::OnceLock;

/// An instruction-set level a kernel can be compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Portable Rust, no explicit SIMD.
    Scalar,
    /// x86-64 AVX2 with FMA.
    Avx2,
    /// x86-64 AVX-512 F (512-bit vectors, two FMA ports on the target CPUs).
    Avx512,
}

impl Isa {
    /// The name used by `RIGEL_ISA`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Parses a `RIGEL_ISA` value.
    pub fn from_name(name: &str) -> Option<Isa> {
        match name.trim().to_ascii_lowercase().as_str() {
            "scalar" => Some(Isa::Scalar),
            "avx2" => Some(Isa::Avx2),
            "avx512" => Some(Isa::Avx512),
            _ => None,
        }
    }

    /// Whether this CPU can run code compiled for `self`.
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

/// Every level this CPU supports, lowest first. Tests iterate over it.
pub fn supported() -> Vec<Isa> {
    [Isa::Scalar, Isa::Avx2, Isa::Avx512].into_iter().filter(|isa| isa.is_supported()).collect()
}

/// The level kernels use: `RIGEL_ISA` when it names a supported level, else the best supported one.
/// An unknown or unsupported `RIGEL_ISA` falls back to detection with a message on stderr.
pub fn active() -> Isa {
    static ACTIVE: OnceLock<Isa> = OnceLock::new();
    *ACTIVE.get_or_init(|| {
        let best = *supported().last().expect("scalar is always supported");
        match std::env::var("RIGEL_ISA") {
            Ok(value) => match Isa::from_name(&value) {
                Some(isa) if isa.is_supported() => isa,
                _ => {
                    eprintln!(
                        "rigel: RIGEL_ISA={value:?} is not a supported level here; using {}",
                        best.name()
                    );
                    best
                }
            },
            Err(_) => best,
        }
    })
}
