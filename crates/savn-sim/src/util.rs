//! Small shared helpers.

use std::io::Write;
use std::path::Path;

use crate::error::{Result, SimError};

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so a
/// failure never leaves a partial file behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| SimError::io(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        return Err(SimError::io(path, e));
    }
    Ok(())
}

/// A small deterministic generator of uniform numbers in [0, 1) (xorshift64, 53-bit
/// mantissa) from a nonzero seed: for tests and examples that must replay the same draws.
pub fn xorshift_unit(seed: u64) -> impl FnMut() -> f64 {
    let mut x = seed;
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash step.
pub fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A deterministic RNG from a tuple of integers (seed, scene, index, ...): the same parts
/// give the same stream on every machine and thread count.
pub fn rng_from(parts: &[u64]) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    let mut h = 0x5A5A_0F0F_1234_5678u64;
    for &p in parts {
        h = splitmix(h ^ p);
    }
    rand_chacha::ChaCha8Rng::seed_from_u64(h)
}

/// A stable 64-bit hash of a string (FNV-1a), for seeding from names.
pub fn hash_str(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

static INTERRUPT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Asks every long core call in this process to stop at its next [`check_interrupt`] (the
/// Python bindings set it when Ctrl-C arrives during a long call, and clear it after).
pub fn request_interrupt(on: bool) {
    INTERRUPT.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// `Err(SimError::Interrupted)` once an interrupt was requested: long loops (graph building,
/// dataset sampling and checks, multi-frame rendering) call it once per row, episode or frame.
#[inline]
pub fn check_interrupt() -> Result<()> {
    if INTERRUPT.load(std::sync::atomic::Ordering::Relaxed) {
        Err(SimError::Interrupted)
    } else {
        Ok(())
    }
}
