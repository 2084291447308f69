//! Length fields checked before a record is parsed.
//!
//! The `mcap` crate reserves the length a string or byte field declares before it reads the
//! bytes, so a corrupt or hostile record declaring a 3.6 GB string inside 60 bytes made the
//! reader allocate 3.6 GB (found by fuzzing). Every length-prefixed field of the record
//! kinds that have them is walked here first: each must fit in the record.

/// A cursor over a record's bytes that fails as soon as a field would run past its end.
struct Fields<'a> {
    data: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Option<()> {
        let end = self.at.checked_add(n)?;
        (end <= self.data.len()).then(|| self.at = end)
    }

    fn u32(&mut self) -> Option<usize> {
        let b = self.data.get(self.at..self.at + 4)?;
        self.at += 4;
        Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }

    fn u64(&mut self) -> Option<u64> {
        let b = self.data.get(self.at..self.at + 8)?;
        self.at += 8;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Some(u64::from_le_bytes(a))
    }

    /// A u32-prefixed string or byte array.
    fn prefixed(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(n)
    }

    /// A u32-byte-length map whose entries are walked by `entry` and must fill it exactly.
    fn map(&mut self, entry: impl Fn(&mut Fields<'_>) -> Option<()>) -> Option<()> {
        let n = self.u32()?;
        let end = self.at.checked_add(n)?;
        if end > self.data.len() {
            return None;
        }
        let mut inner = Fields {
            data: &self.data[..end],
            at: self.at,
        };
        while inner.at < end {
            entry(&mut inner)?;
        }
        self.at = end;
        Some(())
    }
}

/// Whether every length field of a record of `opcode` fits in `data`. Record kinds without
/// such fields pass.
pub fn lengths_fit(opcode: u8, data: &[u8]) -> bool {
    let mut f = Fields { data, at: 0 };
    let strings = |f: &mut Fields<'_>| {
        f.prefixed()?;
        f.prefixed()
    };
    let ok = match opcode {
        // Header: profile, library.
        0x01 => strings(&mut f),
        // Schema: id, name, encoding, data.
        0x03 => f
            .skip(2)
            .and_then(|_| strings(&mut f))
            .and_then(|_| f.prefixed()),
        // Channel: id, schema id, topic, message encoding, metadata map.
        0x04 => f
            .skip(4)
            .and_then(|_| strings(&mut f))
            .and_then(|_| f.map(|m| strings(m))),
        // Message index: channel id, then (time, offset) pairs.
        0x07 => f.skip(2).and_then(|_| f.map(|m| m.skip(16))),
        // Chunk index: 4 u64, offsets map (u16 -> u64), u64, compression, 2 u64.
        0x08 => f
            .skip(32)
            .and_then(|_| f.map(|m| m.skip(10)))
            .and_then(|_| f.skip(8))
            .and_then(|_| f.prefixed())
            .and_then(|_| f.skip(16)),
        // Attachment: 2 u64, name, media type, u64-length data, crc.
        0x09 => f.skip(16).and_then(|_| strings(&mut f)).and_then(|_| {
            let n = usize::try_from(f.u64()?).ok()?;
            f.skip(n)?;
            f.skip(4)
        }),
        // Attachment index: 5 u64, name, media type.
        0x0A => f.skip(40).and_then(|_| strings(&mut f)),
        // Statistics: message count u64, schema count u16, 4 u32 counts, 2 u64 times, then a
        // channel count map (u16 -> u64).
        0x0B => f
            .skip(8 + 2 + 4 * 4 + 8 + 8)
            .and_then(|_| f.map(|m| m.skip(10))),
        // Metadata: name, map of strings.
        0x0C => f.prefixed().and_then(|_| f.map(|m| strings(m))),
        // Metadata index: 2 u64, name.
        0x0D => f.skip(16).and_then(|_| f.prefixed()),
        _ => Some(()),
    };
    ok.is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    #[test]
    fn a_header_that_declares_more_than_it_holds_is_refused() {
        let mut good = string("");
        good.extend(string("radloc"));
        assert!(lengths_fit(0x01, &good));
        let mut bad = 3_636_487_876u32.to_le_bytes().to_vec();
        bad.extend_from_slice(b"short");
        assert!(!lengths_fit(0x01, &bad));
    }

    #[test]
    fn metadata_maps_are_walked_to_their_strings() {
        let mut entries = string("seed");
        entries.extend(string("7"));
        let mut good = string("radloc");
        good.extend((entries.len() as u32).to_le_bytes());
        good.extend(&entries);
        assert!(lengths_fit(0x0C, &good));
        // The map fits, one string in it claims more than the map holds.
        let mut lying = string("seed");
        lying.extend(4_000_000u32.to_le_bytes());
        lying.extend_from_slice(b"7");
        let mut bad = string("radloc");
        bad.extend((lying.len() as u32).to_le_bytes());
        bad.extend(&lying);
        assert!(!lengths_fit(0x0C, &bad));
    }
}
