//! The one `unsafe` operation of lls: memory-mapping a cache file, walled
//! off here so every other line of the crate is safe code.

use std::fs::File;
use std::io;

/// A read-only memory map of a whole file.
#[derive(Debug)]
pub(crate) struct Map {
    map: memmap2::Mmap,
}

impl Map {
    /// Maps `file` (which must be a non-empty regular file) read-only.
    #[allow(
        unsafe_code,
        reason = "memory-mapping a file is inherently unsafe; see SAFETY"
    )]
    pub(crate) fn new(file: &File) -> io::Result<Map> {
        // SAFETY: `Mmap::map` is unsafe because the mapped bytes can change
        // (or vanish) underneath us if another process writes to or truncates
        // the file while it is mapped: a truncation turns later reads into a
        // SIGBUS, and a write breaks the "immutable `&[u8]`" promise. lls
        // never modifies a cache in place: `write_cache` writes a new file
        // and renames it over the old one, which leaves an existing mapping
        // of the old inode intact. The remaining risk, some other program
        // editing or truncating the file while `render` runs, is the one
        // ripgrep accepts for its mmap searcher: a truncation can kill the
        // process with SIGBUS, and an edit can change an index after
        // `Cache::open` validated it, in which case the bounds-checked slice
        // indexing of the consumers panics rather than reading outside any
        // array.
        let map = unsafe { memmap2::Mmap::map(file)? };
        Ok(Map { map })
    }

    /// The mapped bytes.
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.map
    }
}
