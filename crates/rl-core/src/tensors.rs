//! Named tensors with string metadata, stored as a plain safetensors file with an integrity
//! digest.

use std::borrow::Cow;
use std::collections::BTreeMap;

use safetensors::tensor::{Dtype, View};
use sha2::{Digest, Sha256};

use crate::error::{Result, RlError};

/// The metadata key holding the digest.
pub const DIGEST_KEY: &str = "sha256";

/// The data of one tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// 32-bit floats.
    F32(Vec<f32>),
    /// 64-bit floats.
    F64(Vec<f64>),
    /// Bytes (flags).
    U8(Vec<u8>),
    /// Unsigned 64-bit integers (indices, counters).
    U64(Vec<u64>),
}

impl TensorData {
    fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::U8(v) => v.len(),
            Self::U64(v) => v.len(),
        }
    }

    fn dtype(&self) -> Dtype {
        match self {
            Self::F32(_) => Dtype::F32,
            Self::F64(_) => Dtype::F64,
            Self::U8(_) => Dtype::U8,
            Self::U64(_) => Dtype::U64,
        }
    }

    fn dtype_name(&self) -> &'static str {
        match self {
            Self::F32(_) => "F32",
            Self::F64(_) => "F64",
            Self::U8(_) => "U8",
            Self::U64(_) => "U64",
        }
    }

    fn le_bytes(&self) -> Cow<'_, [u8]> {
        fn cat<const N: usize, T: Copy>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Cow<'static, [u8]> {
            Cow::Owned(v.iter().flat_map(|&x| f(x)).collect())
        }
        match self {
            Self::F32(v) => cat(v, f32::to_le_bytes),
            Self::F64(v) => cat(v, f64::to_le_bytes),
            Self::U8(v) => Cow::Borrowed(v),
            Self::U64(v) => cat(v, u64::to_le_bytes),
        }
    }
}

/// One named tensor: a shape and data of that many entries.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// The entries, row-major.
    pub data: TensorData,
}

/// A view that hands the safetensors writer our little-endian bytes.
struct Bytes<'a> {
    dtype: Dtype,
    shape: &'a [usize],
    bytes: Cow<'a, [u8]>,
}

impl View for Bytes<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Named tensors and string metadata, stored as a plain safetensors file with an integrity
/// digest.
///
/// [`Tensors`] is the container of every checkpoint and policy file in the workspace: any
/// safetensors reader (Python's `safetensors.numpy.load_file`, say) opens them, and the JSON
/// state of their owner lives in the file's `__metadata__`. Writing adds the key
/// [`DIGEST_KEY`] to the metadata: the SHA-256 of the contents (below), which reading
/// recomputes, so a flipped byte anywhere in the tensors, their names, shapes or the other
/// metadata is a [`RlError::Tensors`] instead of silently different numbers.
///
/// The digest is SHA-256 over, for every tensor in name order, its name, a zero byte, its
/// dtype (`F32`, `F64`, `U8`, `U64`), a zero byte, each dimension as a little-endian `u64`
/// and its little-endian data bytes; then, for every metadata entry other than the digest in
/// key order, the key, a zero byte, the value and a zero byte. It is written as lower-case
/// hex.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tensors {
    tensors: BTreeMap<String, Tensor>,
    metadata: BTreeMap<String, String>,
}

fn product(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

impl Tensors {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) a tensor; its data must have as many entries as the shape.
    ///
    /// # Errors
    /// [`RlError::Tensors`] when the lengths disagree.
    pub fn insert(
        &mut self,
        name: impl Into<String>,
        shape: &[usize],
        data: TensorData,
    ) -> Result<()> {
        let name = name.into();
        if product(shape) != Some(data.len()) {
            return Err(RlError::tensors(format!(
                "`{name}`: shape {shape:?} does not hold {} entries",
                data.len()
            )));
        }
        self.tensors.insert(
            name,
            Tensor {
                shape: shape.to_vec(),
                data,
            },
        );
        Ok(())
    }

    /// Adds an `f32` tensor (see [`Tensors::insert`]).
    pub fn insert_f32(
        &mut self,
        name: impl Into<String>,
        shape: &[usize],
        data: Vec<f32>,
    ) -> Result<()> {
        self.insert(name, shape, TensorData::F32(data))
    }

    /// Sets a metadata entry.
    pub fn set_meta(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.metadata.insert(key.into(), value.into());
    }

    /// Sets a metadata entry to the JSON of `value`.
    ///
    /// # Errors
    /// [`RlError::Tensors`] when `value` cannot be serialised.
    pub fn set_json<T: serde::Serialize>(
        &mut self,
        key: impl Into<String>,
        value: &T,
    ) -> Result<()> {
        let text = serde_json::to_string(value).map_err(|e| RlError::tensors(e.to_string()))?;
        self.set_meta(key, text);
        Ok(())
    }

    /// A metadata entry.
    ///
    /// # Errors
    /// [`RlError::Tensors`] naming the key when it is missing.
    pub fn meta(&self, key: &str) -> Result<&str> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| RlError::tensors(format!("missing metadata `{key}`")))
    }

    /// A metadata entry parsed from JSON.
    ///
    /// # Errors
    /// [`RlError::Tensors`] naming the key when it is missing or does not parse.
    pub fn json<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T> {
        serde_json::from_str(self.meta(key)?)
            .map_err(|e| RlError::tensors(format!("metadata `{key}`: {e}")))
    }

    /// All metadata entries.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// All tensors by name.
    pub fn tensors(&self) -> &BTreeMap<String, Tensor> {
        &self.tensors
    }

    /// The tensor called `name`.
    ///
    /// # Errors
    /// [`RlError::Tensors`] naming the tensor when it is missing.
    pub fn get(&self, name: &str) -> Result<&Tensor> {
        self.tensors
            .get(name)
            .ok_or_else(|| RlError::tensors(format!("missing tensor `{name}`")))
    }

    /// The `f32` data of `name`, checked against `shape` when given.
    ///
    /// # Errors
    /// [`RlError::Tensors`] when it is missing, of another dtype or of another shape.
    pub fn f32s(&self, name: &str, shape: Option<&[usize]>) -> Result<&[f32]> {
        match self.checked(name, shape)? {
            TensorData::F32(v) => Ok(v),
            other => Err(RlError::tensors(format!(
                "`{name}`: expected F32, found {}",
                other.dtype_name()
            ))),
        }
    }

    /// The `u64` data of `name` (see [`Tensors::f32s`]).
    ///
    /// # Errors
    /// As [`Tensors::f32s`].
    pub fn u64s(&self, name: &str, shape: Option<&[usize]>) -> Result<&[u64]> {
        match self.checked(name, shape)? {
            TensorData::U64(v) => Ok(v),
            other => Err(RlError::tensors(format!(
                "`{name}`: expected U64, found {}",
                other.dtype_name()
            ))),
        }
    }

    /// The `u8` data of `name` (see [`Tensors::f32s`]).
    ///
    /// # Errors
    /// As [`Tensors::f32s`].
    pub fn u8s(&self, name: &str, shape: Option<&[usize]>) -> Result<&[u8]> {
        match self.checked(name, shape)? {
            TensorData::U8(v) => Ok(v),
            other => Err(RlError::tensors(format!(
                "`{name}`: expected U8, found {}",
                other.dtype_name()
            ))),
        }
    }

    fn checked(&self, name: &str, shape: Option<&[usize]>) -> Result<&TensorData> {
        let t = self.get(name)?;
        if let Some(shape) = shape
            && t.shape != shape
        {
            return Err(RlError::tensors(format!(
                "`{name}`: expected shape {shape:?}, found {:?}",
                t.shape
            )));
        }
        Ok(&t.data)
    }

    /// Moves every tensor and metadata entry of `other` in under `prefix` (`"agent."`, say),
    /// so several owners can share one file.
    pub fn nest(&mut self, prefix: &str, other: Tensors) {
        for (k, v) in other.tensors {
            self.tensors.insert(format!("{prefix}{k}"), v);
        }
        for (k, v) in other.metadata {
            if k != DIGEST_KEY {
                self.metadata.insert(format!("{prefix}{k}"), v);
            }
        }
    }

    /// The entries under `prefix`, with the prefix removed (the inverse of [`Tensors::nest`]).
    pub fn unnest(&self, prefix: &str) -> Tensors {
        let strip = |k: &String| k.strip_prefix(prefix).map(str::to_owned);
        Tensors {
            tensors: self
                .tensors
                .iter()
                .filter_map(|(k, v)| strip(k).map(|k| (k, v.clone())))
                .collect(),
            metadata: self
                .metadata
                .iter()
                .filter_map(|(k, v)| strip(k).map(|k| (k, v.clone())))
                .collect(),
        }
    }

    /// The SHA-256 of the contents, as written under [`DIGEST_KEY`] (see [`Tensors`]).
    pub fn digest(&self) -> String {
        let mut h = Sha256::new();
        for (name, t) in &self.tensors {
            h.update(name.as_bytes());
            h.update([0]);
            h.update(t.data.dtype_name().as_bytes());
            h.update([0]);
            for &d in &t.shape {
                h.update((d as u64).to_le_bytes());
            }
            h.update(t.data.le_bytes());
        }
        for (k, v) in &self.metadata {
            if k != DIGEST_KEY {
                h.update(k.as_bytes());
                h.update([0]);
                h.update(v.as_bytes());
                h.update([0]);
            }
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The safetensors file, with the digest in its metadata.
    ///
    /// # Errors
    /// [`RlError::Tensors`] when the safetensors writer refuses the set.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut metadata: std::collections::HashMap<String, String> = self
            .metadata
            .iter()
            .filter(|(k, _)| k.as_str() != DIGEST_KEY)
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        metadata.insert(DIGEST_KEY.to_owned(), self.digest());
        let views: Vec<(String, Bytes<'_>)> = self
            .tensors
            .iter()
            .map(|(name, t)| {
                (
                    name.clone(),
                    Bytes {
                        dtype: t.data.dtype(),
                        shape: &t.shape,
                        bytes: t.data.le_bytes(),
                    },
                )
            })
            .collect();
        let bytes = safetensors::serialize(views, Some(metadata))
            .map_err(|e| RlError::tensors(e.to_string()))?;
        canonical_header(&bytes)
    }

    /// Reads a file written by [`Tensors::to_bytes`] and checks its digest.
    ///
    /// # Errors
    /// [`RlError::Tensors`] when the bytes are not a safetensors file, hold a dtype other
    /// than F32/F64/U8/U64, lack the digest, or do not match it.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| RlError::tensors(format!("not a readable safetensors file: {e}")))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| RlError::tensors(format!("not a readable safetensors file: {e}")))?;
        let mut out = Tensors::new();
        if let Some(meta) = header.metadata() {
            out.metadata = meta.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        }
        for (name, view) in st.iter() {
            let raw = view.data();
            let data = match view.dtype() {
                Dtype::F32 => TensorData::F32(
                    raw.chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
                Dtype::F64 => TensorData::F64(
                    raw.chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                        .collect(),
                ),
                Dtype::U8 => TensorData::U8(raw.to_vec()),
                Dtype::U64 => TensorData::U64(
                    raw.chunks_exact(8)
                        .map(|c| u64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                        .collect(),
                ),
                other => {
                    return Err(RlError::tensors(format!(
                        "`{name}`: unsupported dtype {other:?}"
                    )));
                }
            };
            out.insert(name, view.shape(), data)?;
        }
        let stored = out.metadata.get(DIGEST_KEY).ok_or_else(|| {
            RlError::tensors("no digest: not written by this library, or stripped")
        })?;
        let actual = out.digest();
        if *stored != actual {
            return Err(RlError::tensors(format!(
                "digest mismatch (stored {stored}, contents {actual}): the file is corrupt"
            )));
        }
        Ok(out)
    }
}

/// The same file with its JSON header's keys (and the metadata's) in sorted order: the
/// safetensors writer keeps the metadata in a hash map, whose order changes from run to
/// run, and the same contents must give the same bytes.
fn canonical_header(bytes: &[u8]) -> Result<Vec<u8>> {
    let bad = || RlError::tensors("the safetensors writer produced an unreadable header");
    let n = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .and_then(|n| usize::try_from(n).ok())
        .ok_or_else(bad)?;
    let header = bytes.get(8..8 + n).ok_or_else(bad)?;
    let value: serde_json::Value = serde_json::from_slice(header).map_err(|_| bad())?;
    fn sorted(v: serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let m: BTreeMap<String, serde_json::Value> =
                    m.into_iter().map(|(k, v)| (k, sorted(v))).collect();
                serde_json::to_value(m).unwrap_or(serde_json::Value::Null)
            }
            other => other,
        }
    }
    let mut text = serde_json::to_vec(&sorted(value)).map_err(|_| bad())?;
    // The data section must start 8-byte aligned, as the writer pads.
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Tensors {
        let mut t = Tensors::new();
        t.insert_f32(
            "w",
            &[2, 3],
            vec![1.0, -2.0, 3.5, 0.0, f32::MIN_POSITIVE, 7.0],
        )
        .unwrap();
        t.insert("flags", &[3], TensorData::U8(vec![0, 1, 3]))
            .unwrap();
        t.insert("idx", &[2], TensorData::U64(vec![u64::MAX, 5]))
            .unwrap();
        t.insert("x", &[1], TensorData::F64(vec![std::f64::consts::PI]))
            .unwrap();
        t.set_meta("kind", "test");
        t
    }

    #[test]
    fn round_trip_is_exact_and_carries_the_digest() {
        let t = sample();
        let bytes = t.to_bytes().unwrap();
        let back = Tensors::from_bytes(&bytes).unwrap();
        assert_eq!(back.tensors(), t.tensors());
        assert_eq!(back.meta("kind").unwrap(), "test");
        assert_eq!(back.meta(DIGEST_KEY).unwrap(), t.digest());
        assert_eq!(back.f32s("w", Some(&[2, 3])).unwrap()[2], 3.5);
        assert!(back.f32s("w", Some(&[3, 2])).is_err());
        assert!(back.u64s("w", None).is_err());
        assert!(back.f32s("missing", None).is_err());
    }

    #[test]
    fn the_same_contents_give_the_same_bytes() {
        let mut t = sample();
        for k in 0..20 {
            t.set_meta(format!("key{k}"), format!("value{k}"));
        }
        let first = t.to_bytes().unwrap();
        for _ in 0..10 {
            assert_eq!(t.clone().to_bytes().unwrap(), first);
        }
        assert_eq!(Tensors::from_bytes(&first).unwrap(), t.clone().tap_digest());
    }

    impl Tensors {
        /// The set as read back: with its digest in the metadata.
        fn tap_digest(mut self) -> Self {
            let d = self.digest();
            self.set_meta(DIGEST_KEY, d);
            self
        }
    }

    #[test]
    fn shape_and_length_must_agree() {
        let mut t = Tensors::new();
        let e = t.insert_f32("w", &[2, 2], vec![0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("`w`"), "{e}");
    }

    #[test]
    fn every_flipped_data_byte_is_caught() {
        let bytes = sample().to_bytes().unwrap();
        let header = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        for pos in 8 + header..bytes.len() {
            let mut bad = bytes.clone();
            bad[pos] ^= 0x10;
            let e = Tensors::from_bytes(&bad).unwrap_err();
            assert!(e.to_string().contains("digest mismatch"), "byte {pos}: {e}");
        }
    }

    #[test]
    fn nesting_round_trips() {
        let mut outer = Tensors::new();
        outer.set_meta("runner", "{}");
        outer.nest("agent.", sample());
        assert!(outer.get("agent.w").is_ok());
        let inner = outer.unnest("agent.");
        assert_eq!(inner.tensors(), sample().tensors());
        assert_eq!(inner.meta("kind").unwrap(), "test");
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_and_mutations_never_panic_nor_load(
            noise in proptest::collection::vec(proptest::num::u8::ANY, 0..256),
            pos in 0usize..10_000,
            val in proptest::num::u8::ANY,
        ) {
            proptest::prop_assert!(Tensors::from_bytes(&noise).is_err());
            let mut bytes = sample().to_bytes().unwrap();
            let p = pos % bytes.len();
            bytes[p] = val;
            // A changed byte breaks the file or its digest, or (header whitespace) changes
            // nothing that is read: it never loads different contents.
            if let Ok(back) = Tensors::from_bytes(&bytes) {
                proptest::prop_assert_eq!(back, Tensors::from_bytes(&sample().to_bytes().unwrap()).unwrap());
            }
        }
    }
}
