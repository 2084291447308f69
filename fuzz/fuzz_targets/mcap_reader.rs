//! radloc's MCAP reader on arbitrary bytes (truncated, bit-flipped, hostile logs): it reads
//! what it can and says where it stopped, never panics.
#![no_main]

use std::io::Write;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(mut file) = tempfile::NamedTempFile::new() else {
        return;
    };
    if file.write_all(data).is_err() {
        return;
    }
    if let Ok(log) = radloc::log::reader::read_log(file.path(), &|_| true) {
        assert!(log.complete || log.stopped.is_some());
    }
});
