//! The file under the MCAP writer, kept readable by every reader at every flush.
//!
//! Between flushes, what the writer emits (whole chunks: it builds them in memory) is held
//! here. A flush writes it at the end of the data so far, followed by a stand-in trailer: a
//! DataEnd record, a Footer with no summary (`summary_start = 0`) and the closing magic. The
//! next flush writes over that trailer. So after `kill -9` the file ends with the trailer
//! of its last flush, and readers that start from the footer, like Python mcap's default
//! `make_reader`, find "no summary" and read the data linearly, up to that flush. `finish`
//! writes the real summary and footer the same way and trims the file to them.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// DataEnd (opcode 0x0F, CRC 0: not computed), Footer (opcode 0x02, summary_start 0,
/// summary_offset_start 0, CRC 0), magic.
fn trailer() -> Vec<u8> {
    let mut t = Vec::with_capacity(9 + 4 + 9 + 20 + 8);
    t.push(0x0F);
    t.extend_from_slice(&4u64.to_le_bytes());
    t.extend_from_slice(&0u32.to_le_bytes());
    t.push(0x02);
    t.extend_from_slice(&20u64.to_le_bytes());
    t.extend_from_slice(&[0u8; 20]);
    t.extend_from_slice(MAGIC);
    t
}

/// Whether a footer record's content says "no summary": the stand-in trailer of a log whose
/// writer stopped after a flush.
pub fn is_stand_in_footer(summary_start: u64) -> bool {
    summary_start == 0
}

pub struct FlushSink {
    file: File,
    /// Where the data written so far ends (and the stand-in trailer starts).
    end: u64,
    pending: Vec<u8>,
}

impl FlushSink {
    pub fn new(file: File) -> FlushSink {
        FlushSink {
            file,
            end: 0,
            pending: Vec::new(),
        }
    }

    /// Write what is pending and a stand-in trailer after it. With `last`, the pending bytes
    /// end the file themselves (the writer's own summary and footer).
    fn commit(&mut self, last: bool) -> std::io::Result<()> {
        let mut out = std::mem::take(&mut self.pending);
        let data_len = out.len() as u64;
        if !last {
            out.extend_from_slice(&trailer());
        }
        self.file.seek(SeekFrom::Start(self.end))?;
        self.file.write_all(&out)?;
        self.end += data_len;
        if last {
            self.file.set_len(self.end)?;
        }
        self.file.flush()
    }

    /// The writer has finished: write its summary and footer in place of the stand-in.
    pub fn finish(&mut self) -> std::io::Result<()> {
        self.commit(true)
    }
}

impl Write for FlushSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }

    /// The MCAP writer flushes its sink after closing a chunk on `Writer::flush`.
    fn flush(&mut self) -> std::io::Result<()> {
        self.commit(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_flush_leaves_a_file_that_ends_in_a_footer_and_finish_trims_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.bin");
        let mut sink = FlushSink::new(File::create(&path).unwrap());
        sink.write_all(b"0123456789").unwrap();
        sink.flush().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..10], b"0123456789");
        assert_eq!(&bytes[bytes.len() - 8..], MAGIC);
        assert_eq!(bytes.len(), 10 + trailer().len());
        // The next flush overwrites the stand-in.
        sink.write_all(b"abc").unwrap();
        sink.flush().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..13], b"0123456789abc");
        assert_eq!(bytes.len(), 13 + trailer().len());
        sink.write_all(b"END").unwrap();
        sink.finish().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"0123456789abcEND");
    }
}
