//! The streaming decoder: resynchronising packet extraction from arbitrary serial bytes.

use super::frame::{check_frame, layout_in_place, packet_from, FrameError, Layout};
use super::packet::Packet;
use super::{CRC_LEN, DEFAULT_CAPACITY, MIN_PACKET_LEN, PREFIX_LEN, STUFF_PATTERN};

/// What a [`StreamDecoder`] has seen and thrown away since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Valid packets returned.
    pub packets: u64,
    /// Wire bytes of the packets returned. Every byte fed is counted once: in `packet_bytes`,
    /// in `garbage_bytes`, or still [`buffered`](StreamDecoder::buffered).
    pub packet_bytes: u64,
    /// Candidate packets whose CRC did not match (each also counted in `garbage_bytes` as it
    /// is discarded, one header byte at a time while resynchronising).
    pub crc_errors: u64,
    /// `FF FF FD` followed by a reserved byte other than `00`, or an ID of 253 / 255.
    pub bad_headers: u64,
    /// Headers with a length field below 3 or a packet longer than the decoder's capacity.
    pub bad_lengths: u64,
    /// CRC-valid status packets without an ERROR byte.
    pub malformed: u64,
    /// Partial packets dropped by [`StreamDecoder::reset`] or
    /// [`StreamDecoder::flush_next`].
    pub truncated: u64,
    /// Every byte discarded, for whatever reason (never part of a returned packet).
    pub garbage_bytes: u64,
}

/// What the decoder found at the start of its buffer.
enum Scan {
    NeedMore,
    Discard { bytes: usize },
    Frame { total: usize },
}

/// A streaming Protocol 2.0 decoder with a fixed buffer of `N` bytes (the longest packet it
/// accepts, on the wire). Feed it bytes as they arrive in any chunking; it returns each
/// complete, CRC-valid packet once, and skips everything else, resynchronising on the next
/// header: after a bad CRC it rescans from the byte after the failed header, so a valid packet
/// hidden inside a corrupt or truncated one is still found.
///
/// Typical use (allocation-free):
///
/// ```
/// use quadpipe_shared::proto::dynamixel::{StreamDecoder, encode_ping};
/// let mut out = [0u8; 16];
/// let n = encode_ping(1, &mut out).unwrap();
/// let mut decoder = StreamDecoder::new();
/// let mut ids = [0u8; 4];
/// let mut found = 0;
/// decoder.feed_all(&out[..n], |packet| {
///     ids[found] = packet.id;
///     found += 1;
/// });
/// assert_eq!((found, ids[0]), (1, 1));
/// ```
#[derive(Debug, Clone)]
pub struct StreamDecoder<const N: usize = DEFAULT_CAPACITY> {
    buf: [u8; N],
    len: usize,
    /// Length of the packet returned last; removed from the buffer at the next call.
    consumed: usize,
    stats: DecoderStats,
}

impl StreamDecoder {
    /// A decoder with the default capacity ([`DEFAULT_CAPACITY`] bytes).
    pub const fn new() -> Self {
        Self::with_capacity()
    }
}

impl<const N: usize> Default for StreamDecoder<N> {
    fn default() -> Self {
        Self::with_capacity()
    }
}

impl<const N: usize> StreamDecoder<N> {
    /// A decoder accepting packets of up to `N` bytes on the wire (`N` ≥ [`MIN_PACKET_LEN`],
    /// checked at compile time).
    pub const fn with_capacity() -> Self {
        const { assert!(N >= MIN_PACKET_LEN, "StreamDecoder capacity below one packet") };
        Self {
            buf: [0; N],
            len: 0,
            consumed: 0,
            stats: DecoderStats {
                packets: 0,
                packet_bytes: 0,
                crc_errors: 0,
                bad_headers: 0,
                bad_lengths: 0,
                malformed: 0,
                truncated: 0,
                garbage_bytes: 0,
            },
        }
    }

    /// Counters of packets and discarded bytes so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes held that are not yet a complete packet (nor the packet returned last).
    pub fn buffered(&self) -> usize {
        self.len - self.consumed.min(self.len)
    }

    /// Drops everything buffered, counting a partial packet as truncated. Prefer draining
    /// [`flush_next`](Self::flush_next), which still returns complete packets.
    pub fn reset(&mut self) {
        self.release_consumed();
        if self.len > 0 {
            self.stats.truncated += 1;
            self.discard(self.len);
        }
    }

    /// Appends as many of `bytes` as fit and returns how many were taken. Call
    /// [`next_packet`](Self::next_packet) until it returns `None` before feeding again: that
    /// always leaves room, so every call after such a drain takes at least one byte.
    pub fn feed(&mut self, bytes: &[u8]) -> usize {
        self.release_consumed();
        let free = self.buf.get_mut(self.len..).unwrap_or_default();
        let n = free.len().min(bytes.len());
        if let (Some(dst), Some(src)) = (free.get_mut(..n), bytes.get(..n)) {
            dst.copy_from_slice(src);
            self.len += n;
        }
        n
    }

    /// Feeds one byte and returns the packet it completes, if any. If one byte completes more
    /// than one packet (possible while resynchronising), the others come from later calls or
    /// from [`next_packet`](Self::next_packet).
    pub fn push(&mut self, byte: u8) -> Option<Packet<'_>> {
        self.release_consumed();
        if self.len >= N {
            // Only reachable when `feed` was used without draining: make room.
            self.discard(1);
        }
        self.feed(&[byte]);
        self.next_packet()
    }

    /// Feeds all of `bytes`, calling `on_packet` for every packet found, in order.
    pub fn feed_all(&mut self, mut bytes: &[u8], mut on_packet: impl FnMut(Packet<'_>)) {
        loop {
            while let Some(packet) = self.next_packet() {
                on_packet(packet);
            }
            if bytes.is_empty() {
                return;
            }
            let taken = self.feed(bytes);
            if taken == 0 {
                // Unreachable while every accepted frame fits the buffer; never spin.
                self.discard(1);
            }
            bytes = bytes.get(taken..).unwrap_or_default();
        }
    }

    /// The next complete packet in the buffer, if any, discarding garbage on the way. The
    /// packet borrows the decoder and is removed from the buffer by the next call.
    pub fn next_packet(&mut self) -> Option<Packet<'_>> {
        self.next(false)
    }

    /// Like [`next_packet`](Self::next_packet), for when the line has gone idle (e.g. the
    /// driver's response timeout expired): an incomplete packet will never complete, so it is
    /// dropped (counted in `truncated`) and the bytes after its first header byte are rescanned,
    /// so complete packets that a corrupt length field had swallowed are still returned. Call
    /// until it returns `None`; the buffer is then empty.
    pub fn flush_next(&mut self) -> Option<Packet<'_>> {
        self.next(true)
    }

    fn next(&mut self, flush: bool) -> Option<Packet<'_>> {
        self.release_consumed();
        loop {
            match self.scan() {
                Scan::NeedMore if flush && self.len > 0 => self.drop_incomplete(),
                Scan::NeedMore => return None,
                Scan::Discard { bytes } => self.discard(bytes),
                Scan::Frame { total } => {
                    if let Some(layout) = self.layout_frame(total) {
                        self.consumed = total;
                        self.stats.packets += 1;
                        self.stats.packet_bytes += total as u64;
                        let region = self.buf.get(PREFIX_LEN..total)?;
                        return packet_from(region, layout);
                    }
                    self.stats.malformed += 1;
                    self.discard(total);
                }
            }
        }
    }

    /// Drops the incomplete candidate at the front, resynchronising on the next header.
    fn drop_incomplete(&mut self) {
        if self.len >= PREFIX_LEN {
            self.stats.truncated += 1;
        }
        let bytes = next_header_candidate(self.held(), 1);
        self.discard(bytes);
    }

    fn held(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or_default()
    }

    fn scan(&mut self) -> Scan {
        let held = self.held();
        if held.is_empty() {
            return Scan::NeedMore;
        }
        match check_frame(held, N) {
            Ok(total) => Scan::Frame { total },
            Err(FrameError::Incomplete) => Scan::NeedMore,
            Err(error) => {
                let bytes = next_header_candidate(held, 1);
                match error {
                    FrameError::BadCrc { .. } => self.stats.crc_errors += 1,
                    FrameError::BadReserved | FrameError::BadId(_) => self.stats.bad_headers += 1,
                    FrameError::BadLength(_) => self.stats.bad_lengths += 1,
                    FrameError::NotHeader | FrameError::Incomplete => {}
                }
                Scan::Discard { bytes }
            }
        }
    }

    /// Unstuffs the CRC-valid frame of `total` bytes at the start of the buffer in place.
    fn layout_frame(&mut self, total: usize) -> Option<Layout> {
        let id = *self.buf.get(4)?;
        let region = self.buf.get_mut(PREFIX_LEN..total - CRC_LEN)?;
        layout_in_place(id, region).ok()
    }

    fn release_consumed(&mut self) {
        if self.consumed > 0 {
            let n = self.consumed;
            self.consumed = 0;
            self.remove_front(n);
        }
    }

    /// Throws away the first `n` buffered bytes, counting them as garbage.
    fn discard(&mut self, n: usize) {
        let n = self.remove_front(n);
        self.stats.garbage_bytes += n as u64;
    }

    fn remove_front(&mut self, n: usize) -> usize {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
        n
    }
}

/// The first index `>= from` where a header could start: `FF FF FD`, or a prefix of it that
/// runs to the end of `buf`. Returns `buf.len()` when there is none.
fn next_header_candidate(buf: &[u8], from: usize) -> usize {
    (from..buf.len())
        .find(|&i| buf.get(i..).unwrap_or_default().iter().zip(STUFF_PATTERN).all(|(b, h)| *b == h))
        .unwrap_or(buf.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_candidate_search() {
        assert_eq!(next_header_candidate(&[0, 0xFF, 0xFF, 0xFD, 0], 1), 1);
        assert_eq!(next_header_candidate(&[0xFF, 0xFF, 0xFD, 0xFF], 1), 3);
        assert_eq!(next_header_candidate(&[0xFF, 0xFF, 0xFD, 1, 2], 1), 5);
        assert_eq!(next_header_candidate(&[0xFF, 0xFF], 1), 1);
        assert_eq!(next_header_candidate(&[], 1), 0);
    }
}
