//! Little-endian byte encoding helpers for checkpoints and the serialised replay buffer.

use crate::error::{Result, corrupt};

/// Appends little-endian scalars to a byte vector.
#[derive(Default)]
pub(crate) struct ByteWriter {
    pub(crate) buf: Vec<u8>,
}

impl ByteWriter {
    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32s(&mut self, v: &[f32]) {
        self.buf.reserve(4 * v.len());
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
    pub(crate) fn bytes(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.buf.extend_from_slice(v);
    }
}

/// Reads little-endian scalars, failing with [`crate::Td3Error::Corrupt`] on truncation.
pub(crate) struct ByteReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> ByteReader<'a> {
    pub(crate) fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| corrupt(format!("truncated: need {n} bytes at offset {}", self.pos)))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    pub(crate) fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    pub(crate) fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        // `take(4)` returned exactly four bytes.
        Ok(u32::from_le_bytes(b.try_into().expect("4 bytes")))
    }
    pub(crate) fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        // `take(8)` returned exactly eight bytes.
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    /// A length that must fit in memory: rejects values larger than the remaining input
    /// divided by `elem_bytes`, so corrupt headers cannot trigger huge allocations.
    pub(crate) fn len(&mut self, elem_bytes: usize) -> Result<usize> {
        let v = self.u64()?;
        let left = (self.data.len() - self.pos) as u64;
        if v.saturating_mul(elem_bytes.max(1) as u64) > left {
            return Err(corrupt(format!(
                "length {v} exceeds the remaining {left} bytes"
            )));
        }
        Ok(v as usize)
    }
    pub(crate) fn f32s_into(&mut self, n: usize, out: &mut Vec<f32>) -> Result<()> {
        let b = self.take(n.checked_mul(4).ok_or_else(|| corrupt("length overflow"))?)?;
        out.extend(
            b.chunks_exact(4)
                // `chunks_exact(4)` yields four-byte chunks only.
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))),
        );
        Ok(())
    }
    pub(crate) fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.len(1)?;
        self.take(n)
    }
    pub(crate) fn is_at_end(&self) -> bool {
        self.pos == self.data.len()
    }
}
