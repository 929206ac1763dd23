//! Keyframes: the flight core's whole state at the end of a cycle, so that a recording joined
//! while a flight is under way (or one that lost records) replays from there instead of only
//! from cycle 0.
//!
//! A keyframe is the [`Pipeline`] in postcard's encoding (exact: every `f64` as its 8 bytes),
//! written into a fixed buffer without allocating. Postcard does not describe itself, so a
//! keyframe carries the build it came from (a hash of the core's sources), and one from
//! another build is refused rather than misread. It carries the configuration the core was
//! built from too (a hash of that core before its first cycle), so that a replay from it with
//! a file's configuration knows whether the file holds control's; and a checksum of what it
//! holds, so that one damaged since it was taken is refused rather than read as a state.

use crate::msg::Stamped;
use crate::{Config, Pipeline};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Bytes a keyframe can hold; the standard world's pipeline takes about a third of it.
pub const KEYFRAME_BYTES: usize = 8192;

/// Control sends a keyframe once a second of cycles while recording.
pub fn keyframe_every_cycles(rate_hz: f64) -> u64 {
    if rate_hz.is_finite() && rate_hz >= 1.0 {
        rate_hz.round() as u64
    } else {
        1
    }
}

/// Whether a keyframe follows cycle `seq` when one comes every `every` cycles: after the last
/// cycle of each `every` (cycles `every − 1`, `2·every − 1`, …).
pub fn due_after(seq: u64, every: u64) -> bool {
    let every = every.max(1);
    seq % every == every - 1
}

/// `control/keyframe`: the flight core's state after cycle `seq`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Keyframe {
    /// When it was sent.
    pub stamp_ns: u64,
    /// The cycle whose `step` the state follows: a replay from it starts at cycle `seq + 1`.
    pub seq: u64,
    /// The build that wrote it ([`build_fingerprint`]).
    pub fingerprint: [u8; 32],
    /// The configuration the flight core was built from ([`core_config_hash`]).
    pub core_config: u64,
    /// Bytes of `state` in use.
    pub len: u64,
    /// CRC-32 of the cycle, fingerprint, configuration and state in use ([`Keyframe::content_checksum`]).
    pub checksum: u64,
    pub state: [u8; KEYFRAME_BYTES],
}

impl Default for Keyframe {
    fn default() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

impl Stamped for Keyframe {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

impl Keyframe {
    /// An empty keyframe of a flight core built from `cfg`: each capture into it says so.
    pub fn of_core_built_from(cfg: &Config) -> Box<Self> {
        let mut keyframe: Box<Self> = Box::default();
        keyframe.core_config = core_config_hash(cfg);
        keyframe
    }

    /// Takes `pipeline`'s state after cycle `seq` (not `stamp_ns`, nor `core_config`, which
    /// stays as it was made). Allocates nothing.
    pub fn capture(&mut self, seq: u64, pipeline: &Pipeline) -> Result<(), KeyframeError> {
        self.seq = seq;
        self.fingerprint = build_fingerprint();
        self.len = 0;
        self.len = encode(pipeline, &mut self.state)? as u64;
        self.checksum = self.content_checksum();
        Ok(())
    }

    /// The bytes of the state in use (none when `len` is damaged).
    pub fn state_bytes(&self) -> &[u8] {
        usize::try_from(self.len).ok().and_then(|n| self.state.get(..n)).unwrap_or(&[])
    }

    /// The checksum of what the keyframe holds now: CRC-32 (IEEE) of the cycle, fingerprint,
    /// core configuration, length and state in use. Allocates nothing.
    pub fn content_checksum(&self) -> u64 {
        let mut crc = crc32fast::Hasher::new();
        crc.update(&self.seq.to_le_bytes());
        crc.update(&self.fingerprint);
        crc.update(&self.core_config.to_le_bytes());
        crc.update(&self.len.to_le_bytes());
        crc.update(self.state_bytes());
        u64::from(crc.finalize())
    }

    /// Whether the keyframe is as it was taken: its state's length, then its checksum (which
    /// covers its cycle and build too, so neither is to be trusted before this).
    pub fn intact(&self) -> Result<(), KeyframeError> {
        if self.state_bytes().is_empty() {
            return Err(KeyframeError::Damaged(format!("it says it holds {} bytes", self.len)));
        }
        if self.checksum != self.content_checksum() {
            return Err(KeyframeError::Damaged(format!(
                "its checksum {:08x} is not that of what it holds ({:08x}): changed since it was taken",
                self.checksum,
                self.content_checksum()
            )));
        }
        Ok(())
    }

    /// Whether this build can read the keyframe back: [`Self::intact`], then its build.
    pub fn verify(&self) -> Result<(), KeyframeError> {
        self.intact()?;
        check_build(&self.fingerprint)
    }

    /// The pipeline it holds.
    pub fn pipeline(&self) -> Result<Pipeline, KeyframeError> {
        self.verify()?;
        decode(&self.fingerprint, self.state_bytes())
    }
}

/// What a keyframe must match to be read back: the crate's version and a hash of the core's
/// sources (`build.rs`), so that a keyframe is read only by the build that wrote it.
pub fn build_fingerprint() -> [u8; 32] {
    let mut out = [0u8; 32];
    let name = concat!("quadpipe-shared ", env!("CARGO_PKG_VERSION")).as_bytes();
    let n = name.len().min(24);
    out[..n].copy_from_slice(&name[..n]);
    let sources = u64::from_str_radix(env!("QUADPIPE_CORE_SOURCES_HASH"), 16).unwrap_or_default();
    out[24..].copy_from_slice(&sources.to_le_bytes());
    out
}

/// The configuration a flight core was built from, as a keyframe carries it: FNV-1a over the
/// encoding of the core `cfg` builds, before its first cycle. It covers every setting the core
/// keeps (the RC receiver's whole section among them) and none it does not (the mocap and servo
/// links' addresses and ports, the instance), so two configurations that differ only there give
/// the same. Allocates: call it before a loop, not in one.
pub fn core_config_hash(cfg: &Config) -> u64 {
    let mut bytes = vec![0u8; KEYFRAME_BYTES];
    // A core too large for a keyframe hashes as nothing; it has no keyframes to compare either.
    let used = encode(&Pipeline::new(cfg), &mut bytes).unwrap_or(0);
    bytes[..used]
        .iter()
        .fold(0xcbf2_9ce4_8422_2325, |hash: u64, &byte| (hash ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3))
}

/// Checks that `keyframe` is of a flight core built from `cfg` (its build is
/// [`Keyframe::pipeline`]'s to check).
pub fn check_core_config(keyframe: &Keyframe, cfg: &Config) -> Result<(), KeyframeError> {
    let given = core_config_hash(cfg);
    if keyframe.core_config == given {
        Ok(())
    } else {
        Err(KeyframeError::OtherConfig { keyframe: keyframe.core_config, given })
    }
}

/// A fingerprint for a person: `quadpipe-shared 0.1.0, sources 0123456789abcdef`.
fn describe(fingerprint: &[u8; 32]) -> String {
    let name: String = fingerprint[..24].iter().take_while(|&&b| b != 0).map(|&b| char::from(b)).collect();
    let mut sources = [0u8; 8];
    sources.copy_from_slice(&fingerprint[24..]);
    format!("{name}, sources {:016x}", u64::from_le_bytes(sources))
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KeyframeError {
    #[error("the flight core's state takes more than {KEYFRAME_BYTES} bytes")]
    TooLarge,
    #[error("the keyframe was written by another build of quadpipe ({0})")]
    OtherBuild(String),
    #[error("the keyframe is damaged: {0}")]
    Damaged(String),
    #[error(
        "its flight core was built from another configuration (core configuration {keyframe:016x}; \
         this configuration builds {given:016x})"
    )]
    OtherConfig { keyframe: u64, given: u64 },
}

/// Writes `pipeline` into `out`; returns the bytes used. Allocates nothing.
pub fn encode(pipeline: &Pipeline, out: &mut [u8]) -> Result<usize, KeyframeError> {
    postcard::to_slice(pipeline, out).map(|used| used.len()).map_err(|_| KeyframeError::TooLarge)
}

/// Reads a pipeline back from the bytes [`encode`] wrote, with the fingerprint they came with.
pub fn decode(fingerprint: &[u8; 32], bytes: &[u8]) -> Result<Pipeline, KeyframeError> {
    check_build(fingerprint)?;
    match postcard::take_from_bytes::<Pipeline>(bytes) {
        Ok((pipeline, [])) => Ok(pipeline),
        Ok((_, rest)) => Err(KeyframeError::Damaged(format!("{} bytes left over", rest.len()))),
        Err(e) => Err(KeyframeError::Damaged(e.to_string())),
    }
}

fn check_build(fingerprint: &[u8; 32]) -> Result<(), KeyframeError> {
    if *fingerprint == build_fingerprint() {
        Ok(())
    } else {
        Err(KeyframeError::OtherBuild(format!("{}; this is {}", describe(fingerprint), describe(&build_fingerprint()))))
    }
}

/// Serde for the `#[repr(C)]` messages the core keeps (they are `Pod`: no padding, any bytes
/// valid), as their bytes.
pub(crate) mod pod {
    use super::*;
    use serde::{Deserializer, Serializer};

    pub fn serialize<T: bytemuck::Pod, S: Serializer>(value: &T, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(bytemuck::bytes_of(value))
    }

    pub fn deserialize<'de, T: bytemuck::Pod, D: Deserializer<'de>>(d: D) -> Result<T, D::Error> {
        let bytes: &[u8] = Deserialize::deserialize(d)?;
        bytemuck::try_pod_read_unaligned(bytes).map_err(|_| {
            serde::de::Error::invalid_length(bytes.len(), &format!("{} bytes", std::mem::size_of::<T>()).as_str())
        })
    }

    /// The same for an `Option` of a message.
    pub mod option {
        use super::*;

        struct Ref<'a, T>(&'a T);
        impl<T: bytemuck::Pod> Serialize for Ref<'_, T> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                super::serialize(self.0, s)
            }
        }

        struct Owned<T>(T);
        impl<'de, T: bytemuck::Pod> Deserialize<'de> for Owned<T> {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                super::deserialize(d).map(Owned)
            }
        }

        pub fn serialize<T: bytemuck::Pod, S: Serializer>(value: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
            value.as_ref().map(Ref).serialize(s)
        }

        pub fn deserialize<'de, T: bytemuck::Pod, D: Deserializer<'de>>(d: D) -> Result<Option<T>, D::Error> {
            Ok(Option::<Owned<T>>::deserialize(d)?.map(|Owned(v)| v))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Config, Inputs};

    fn flown(cycles: u64) -> Pipeline {
        let cfg = Config::load_default().expect("the standard config loads");
        let mut pipeline = Pipeline::new(&cfg);
        for i in 0..cycles {
            pipeline.step(1_000_000_000 + i * 1_000_000, &Inputs::default());
        }
        pipeline
    }

    #[test]
    fn a_keyframe_gives_back_a_pipeline_that_encodes_to_the_same_bytes() {
        let mut k = Keyframe::default();
        k.capture(99, &flown(100)).unwrap();
        assert!(k.len > 0 && k.len < KEYFRAME_BYTES as u64 / 2, "{} bytes: the buffer has no margin", k.len);
        let back = k.pipeline().unwrap();
        let mut again = Keyframe::default();
        again.capture(99, &back).unwrap();
        assert_eq!(again.state_bytes(), k.state_bytes());
        assert_eq!(back.outputs(), flown(100).outputs());
    }

    #[test]
    fn a_keyframe_of_another_build_or_a_damaged_one_is_refused_with_the_reason() {
        let mut k = Keyframe::default();
        k.capture(0, &flown(1)).unwrap();
        let mut other = k;
        other.fingerprint[24..].copy_from_slice(&1u64.to_le_bytes());
        // Damaged in its build's name: the checksum says so, not the name.
        assert!(matches!(other.pipeline(), Err(KeyframeError::Damaged(_))));
        // Another build's own keyframe, as that build took it.
        other.checksum = other.content_checksum();
        let err = other.pipeline().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("another build") && err.contains("sources 0000000000000001; this is"), "{err}");
        let mut short = k;
        short.len -= 9;
        assert!(matches!(short.pipeline(), Err(KeyframeError::Damaged(_))));
        let mut long = k;
        long.len += 3;
        assert!(matches!(long.pipeline(), Err(KeyframeError::Damaged(_))));
        let mut nonsense = k;
        nonsense.len = u64::MAX;
        assert!(matches!(nonsense.pipeline(), Err(KeyframeError::Damaged(_))));
        // One byte of the state changed: the checksum says so before the state is read.
        let mut changed = k;
        changed.state[7] ^= 0x10;
        let err = changed.pipeline().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("damaged: its checksum") && err.contains("changed since it was taken"), "{err}");
        let mut moved = k;
        moved.seq += 1;
        assert!(matches!(moved.verify(), Err(KeyframeError::Damaged(_))), "the cycle is covered too");
        assert_eq!(k.verify(), Ok(()));
        assert_eq!(encode(&flown(1), &mut [0u8; 16]), Err(KeyframeError::TooLarge));
    }

    #[test]
    fn a_keyframe_names_the_configuration_of_its_core_and_keeps_it_through_captures() {
        let cfg = Config::load_default().expect("the standard config loads");
        let mut k = Keyframe::of_core_built_from(&cfg);
        k.capture(99, &flown(100)).unwrap();
        assert_eq!(k.core_config, core_config_hash(&cfg));
        assert_eq!(check_core_config(&k, &cfg), Ok(()));
        let mut other = cfg.clone();
        other.profile.pid.yaw.ki += 0.01;
        assert_ne!(core_config_hash(&other), core_config_hash(&cfg));
        let err = check_core_config(&k, &other).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("another configuration"), "{err}");
    }

    #[test]
    fn one_keyframe_a_second_of_cycles() {
        assert_eq!(keyframe_every_cycles(1000.0), 1000);
        assert_eq!(keyframe_every_cycles(499.6), 500);
        for odd in [0.0, -5.0, f64::NAN, f64::INFINITY, 0.5] {
            assert_eq!(keyframe_every_cycles(odd), 1, "{odd}");
        }
        let due: Vec<u64> = (0..3000).filter(|&seq| due_after(seq, 1000)).collect();
        assert_eq!(due, [999, 1999, 2999]);
        assert!(due_after(u64::MAX, 1) && due_after(7, 0));
    }
}
