//! The qbmove frame, with no I/O: `0x3A 0x3A ID LEN CMD DATA... CHK`, the same in both directions.
//!
//! - `LEN` counts `CMD`, `DATA` and `CHK` (so `LEN = 2 + len(DATA)`); the firmware drops a frame
//!   whose `LEN` is 0, 1 or above 128 (`interruptions.c: interrupt_manager`, state `WAIT_LENGTH`).
//! - `CHK` is the XOR of `CMD` and every `DATA` byte; header, `ID` and `LEN` are not included
//!   (`utils.c: LCRChecksum`, checked in `command_processing.c: commProcess`).
//! - Multi-byte fields are big-endian (the device is an 8051 built with Keil C51).
//!
//! [`Decoder`] is incremental: bytes go in as they arrive, in chunks of any size, and whole frames
//! come out. It looks for two consecutive `0x3A` bytes, then takes `ID` and `LEN`; a `LEN` out of
//! range or a checksum that does not match makes it count the failure and search again from the
//! byte after the false start, so a valid frame right behind garbage is still found. It never
//! allocates more than one frame's bytes ahead.

/// The two header bytes, `':' ':'`.
pub const HEADER: [u8; 2] = [0x3A, 0x3A];

/// Wire time of one byte at the bus's 2 Mbaud (8N1: 10 bits).
pub const BYTE_TIME_2MBAUD: std::time::Duration = std::time::Duration::from_nanos(5_000);
/// The largest `LEN` the firmware accepts.
pub const MAX_LEN: u8 = 128;
/// The largest `DATA` a frame carries.
pub const MAX_DATA: usize = MAX_LEN as usize - 2;

/// XOR of `bytes` (the frame's `CHK` over `CMD` and `DATA`).
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |acc, b| acc ^ b)
}

/// One frame: device `id` (0 is the broadcast id), command `cmd` and its data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub id: u8,
    pub cmd: u8,
    pub data: Vec<u8>,
}

/// A frame that cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a frame carries at most {MAX_DATA} data bytes, not {0}")]
pub struct TooLong(pub usize);

impl Frame {
    pub fn new(id: u8, cmd: u8, data: impl Into<Vec<u8>>) -> Self {
        Self { id, cmd, data: data.into() }
    }

    /// Appends the frame's bytes to `out`.
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), TooLong> {
        encode_into(self.id, self.cmd, &self.data, out)
    }

    /// The frame's bytes.
    pub fn encode(&self) -> Result<Vec<u8>, TooLong> {
        let mut out = Vec::with_capacity(self.data.len() + 6);
        self.encode_into(&mut out)?;
        Ok(out)
    }
}

/// Appends frame `id`, `cmd`, `data` to `out` without building a [`Frame`].
pub fn encode_into(id: u8, cmd: u8, data: &[u8], out: &mut Vec<u8>) -> Result<(), TooLong> {
    if data.len() > MAX_DATA {
        return Err(TooLong(data.len()));
    }
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.push(data.len() as u8 + 2);
    out.push(cmd);
    out.extend_from_slice(data);
    out.push(cmd ^ checksum(data));
    Ok(())
}

/// What the decoder has thrown away, since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeCounts {
    /// Whole frames decoded.
    pub frames: u64,
    /// Bytes skipped while searching for a header (garbage, or the start of a dropped frame).
    pub garbage_bytes: u64,
    /// Headers followed by a `LEN` of 0, 1 or above 128.
    pub bad_lengths: u64,
    /// Frames whose `CHK` did not match.
    pub bad_checksums: u64,
}

/// The incremental decoder (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    /// Bytes not yet decoded; a frame's prefix when one has started.
    buf: Vec<u8>,
    counts: DecodeCounts,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Failures and frames so far.
    pub fn counts(&self) -> DecodeCounts {
        self.counts
    }

    /// Bytes held that are not yet a frame.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// Forgets a partial frame (its bytes count as garbage).
    pub fn reset(&mut self) {
        self.counts.garbage_bytes += self.buf.len() as u64;
        self.buf.clear();
    }

    /// Feeds `bytes`; calls `on_frame` for every whole frame they complete, in order.
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Frame)) {
        self.buf.extend_from_slice(bytes);
        let mut at = 0;
        loop {
            match self.scan(at) {
                Scan::Frame { start, end } => {
                    let b = &self.buf[start..end];
                    let frame = Frame { id: b[2], cmd: b[4], data: b[5..b.len() - 1].to_vec() };
                    self.counts.frames += 1;
                    at = end;
                    on_frame(frame);
                }
                Scan::NeedMore { start } => {
                    self.buf.drain(..start);
                    return;
                }
            }
        }
    }

    /// Decodes one frame from `bytes` alone, none if they hold none (a convenience for tests and
    /// replies read whole).
    pub fn decode_all(bytes: &[u8]) -> (Vec<Frame>, DecodeCounts) {
        let mut d = Decoder::new();
        let mut frames = Vec::new();
        d.push(bytes, |f| frames.push(f));
        (frames, d.counts())
    }

    /// Looks for the next frame in `buf[at..]`.
    fn scan(&mut self, mut at: usize) -> Scan {
        loop {
            let rest = &self.buf[at..];
            // The header: two consecutive 0x3A.
            let Some(h) = rest.windows(2).position(|w| w == HEADER) else {
                // Keep a trailing 0x3A: it may be the first header byte.
                let keep = usize::from(rest.last() == Some(&HEADER[0]));
                self.counts.garbage_bytes += (rest.len() - keep) as u64;
                return Scan::NeedMore { start: self.buf.len() - keep };
            };
            self.counts.garbage_bytes += h as u64;
            let start = at + h;
            let b = &self.buf[start..];
            if b.len() < 4 {
                return Scan::NeedMore { start };
            }
            let len = b[3];
            if len <= 1 || len > MAX_LEN {
                self.counts.bad_lengths += 1;
                self.counts.garbage_bytes += 1;
                at = start + 1;
                continue;
            }
            let end = start + 4 + len as usize;
            if self.buf.len() < end {
                return Scan::NeedMore { start };
            }
            let body = &self.buf[start + 4..end];
            if checksum(&body[..body.len() - 1]) != body[body.len() - 1] {
                self.counts.bad_checksums += 1;
                self.counts.garbage_bytes += 1;
                at = start + 1;
                continue;
            }
            return Scan::Frame { start, end };
        }
    }
}

enum Scan {
    Frame { start: usize, end: usize },
    NeedMore { start: usize },
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn golden_frames_from_the_firmware_sources() {
        // command_processing.c: the request and reply forms of §5 of the protocol notes.
        assert_eq!(Frame::new(1, 0x00, []).encode().unwrap(), [0x3A, 0x3A, 0x01, 0x02, 0x00, 0x00]);
        assert_eq!(Frame::new(1, 0x84, []).encode().unwrap(), [0x3A, 0x3A, 0x01, 0x02, 0x84, 0x84]);
        assert_eq!(Frame::new(1, 0x80, [0x03]).encode().unwrap(), [0x3A, 0x3A, 0x01, 0x03, 0x80, 0x03, 0x83]);
        assert_eq!(Frame::new(1, 0x8F, [100]).encode().unwrap(), [0x3A, 0x3A, 0x01, 0x03, 0x8F, 0x64, 0xEB]);
        assert_eq!(Frame::new(1, 0x06, [0, 0]).encode().unwrap(), [0x3A, 0x3A, 0x01, 0x04, 0x06, 0x00, 0x00, 0x06]);
        // SET_INPUTS +1000 / -1000.
        assert_eq!(
            Frame::new(1, 0x82, [0x03, 0xE8, 0xFC, 0x18]).encode().unwrap(),
            [0x3A, 0x3A, 0x01, 0x06, 0x82, 0x03, 0xE8, 0xFC, 0x18, 0x8D]
        );
        assert_eq!(Frame::new(1, 0x0, vec![0; 127]).encode(), Err(TooLong(127)));
    }

    #[test]
    fn garbage_bad_lengths_and_bad_checksums_are_skipped_and_counted() {
        let good = Frame::new(3, 0x84, [1, 2, 3, 4, 5, 6]);
        let mut bytes = vec![0xFF, 0x00, 0x3B];
        bytes.extend([0x3A, 0x3A, 0x05, 0x01]); // LEN 1: dropped
        bytes.extend([0x3A, 0x3A, 0x05, 0x03, 0x80, 0x03, 0x00]); // bad CHK
        good.encode_into(&mut bytes).unwrap();
        let (frames, counts) = Decoder::decode_all(&bytes);
        assert_eq!(frames, vec![good]);
        assert_eq!(counts.bad_lengths, 1);
        assert_eq!(counts.bad_checksums, 1);
        assert_eq!(counts.frames, 1);
    }

    #[test]
    fn a_frame_right_behind_a_false_start_is_found() {
        // "::" then a real frame: the false start takes 0x3A as ID and the real header's 0x3A as
        // LEN (58), which needs 58 more bytes; once they are in, the checksum fails and the
        // search resumes inside the false frame, where the real one is.
        let good = Frame::new(1, 0x00, []);
        let mut bytes = vec![0x3A, 0x3A];
        good.encode_into(&mut bytes).unwrap();
        bytes.extend(vec![0xFF; 60]);
        let (frames, _) = Decoder::decode_all(&bytes);
        assert_eq!(frames, vec![good]);
    }

    fn frame() -> impl Strategy<Value = Frame> {
        (any::<u8>(), any::<u8>(), proptest::collection::vec(any::<u8>(), 0..=MAX_DATA))
            .prop_map(|(id, cmd, data)| Frame { id, cmd, data })
    }

    proptest! {
        /// Valid frames, split anywhere, decode to themselves.
        #[test]
        fn frames_split_anywhere_decode_to_themselves(
            frames in proptest::collection::vec(frame(), 0..8),
            cuts in proptest::collection::vec(any::<usize>(), 0..10),
        ) {
            let mut bytes = Vec::new();
            for f in &frames { f.encode_into(&mut bytes).unwrap(); }
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c % (bytes.len() + 1)).collect();
            cuts.push(0);
            cuts.push(bytes.len());
            cuts.sort_unstable();
            let mut d = Decoder::new();
            let mut got = Vec::new();
            for w in cuts.windows(2) { d.push(&bytes[w[0]..w[1]], |f| got.push(f)); }
            prop_assert_eq!(got, frames);
            prop_assert_eq!(d.pending(), 0);
            prop_assert_eq!(d.counts().garbage_bytes, 0);
        }

        /// Frames separated by garbage with no 0x3A in it decode to themselves.
        #[test]
        fn frames_between_garbage_decode_to_themselves(
            parts in proptest::collection::vec(
                (frame(), proptest::collection::vec(any::<u8>().prop_filter("no header byte", |b| *b != 0x3A), 0..20)),
                0..6),
        ) {
            let mut bytes = Vec::new();
            let mut frames = Vec::new();
            for (f, garbage) in parts {
                bytes.extend(&garbage);
                f.encode_into(&mut bytes).unwrap();
                frames.push(f);
            }
            let (got, _) = Decoder::decode_all(&bytes);
            prop_assert_eq!(got, frames);
        }

        /// Any byte stream: no panic, every frame out is valid, and the decoder holds at most one
        /// frame's bytes.
        #[test]
        fn any_bytes_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..8)) {
            let mut d = Decoder::new();
            for c in &chunks {
                d.push(c, |f| {
                    assert!(f.data.len() <= MAX_DATA);
                    assert_eq!(f.cmd ^ checksum(&f.data), f.encode().unwrap().last().copied().unwrap());
                });
                prop_assert!(d.pending() < 4 + MAX_LEN as usize);
            }
        }
    }
}
