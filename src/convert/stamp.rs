//! Convert, between stages 2 and 3 with `--time-source header_stamp`: decoded values, which come in log-time
//! order, → the same values in the order of their own times (`header.stamp`), for the join (which takes
//! every stream in time order).
//!
//! A sensor stamps a message before the recorder logs it, by a latency that differs from topic to topic (a
//! camera's tens of milliseconds, a joint state's one). A value is held until the log clock (the latest log
//! time read) has passed its stamp by [`WINDOW_NS`]; a value stamped earlier than one already handed on
//! (a latency beyond the window) goes to the join late, where it counts as an older value. At most
//! [`MAX_HELD`] values or [`MAX_HELD_BYTES`] of image bytes are held (stamps in a clock far ahead of the log
//! clock): beyond that the earliest are handed on, so memory stays bounded whatever the stamps say.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::decode::Decoded;
use super::roles::Role;

/// How far behind the log clock a stamp may be and still be put in order.
pub(crate) const WINDOW_NS: u64 = 1_000_000_000;
/// Values held at most.
pub(crate) const MAX_HELD: usize = 4096;
/// Image bytes held at most.
pub(crate) const MAX_HELD_BYTES: usize = 256 << 20;

/// One decoded value waiting for its turn.
#[derive(Debug)]
pub struct Held {
    pub time_ns: u64,
    seq: u64,
    pub role: Role,
    pub value: Decoded,
}

impl PartialEq for Held {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Held {}

impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Held {
    /// Reversed (the heap's top is the earliest), ties in arrival order.
    fn cmp(&self, other: &Self) -> Ordering {
        (other.time_ns, other.seq).cmp(&(self.time_ns, self.seq))
    }
}

fn bytes_of(v: &Decoded) -> usize {
    match v {
        Decoded::Image(img) => img.len_bytes(),
        _ => 0,
    }
}

/// The re-ordering buffer of one recording.
#[derive(Debug, Default)]
pub(crate) struct Reorder {
    heap: BinaryHeap<Held>,
    seq: u64,
    bytes: usize,
    clock_ns: u64,
}

impl Reorder {
    /// A value stamped `time_ns`, read at log time `log_time_ns`.
    pub fn push(&mut self, time_ns: u64, log_time_ns: u64, role: Role, value: Decoded) {
        self.clock_ns = self.clock_ns.max(log_time_ns);
        self.bytes += bytes_of(&value);
        self.heap.push(Held {
            time_ns,
            seq: self.seq,
            role,
            value,
        });
        self.seq += 1;
    }

    /// The next value whose turn has come (by the log clock, or because too much is held).
    pub(crate) fn pop_ready(&mut self) -> Option<Held> {
        let top = self.heap.peek()?;
        let due = top.time_ns.saturating_add(WINDOW_NS) <= self.clock_ns;
        if due || self.heap.len() > MAX_HELD || self.bytes > MAX_HELD_BYTES {
            self.pop()
        } else {
            None
        }
    }

    /// The earliest value held, whatever the clock (the end of the recording).
    pub fn pop(&mut self) -> Option<Held> {
        let h = self.heap.pop()?;
        self.bytes -= bytes_of(&h.value);
        Some(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain_ready(r: &mut Reorder) -> Vec<u64> {
        std::iter::from_fn(|| r.pop_ready())
            .map(|h| h.time_ns)
            .collect()
    }

    #[test]
    fn values_come_out_in_stamp_order_once_the_log_clock_has_passed_them() {
        let mut r = Reorder::default();
        let s = WINDOW_NS;
        // Log order: a camera frame stamped 35 ms early, then joint states stamped 2 ms early.
        r.push(s + 65, s + 100, Role::Image, Decoded::Joints(vec![]));
        r.push(s + 98, s + 100, Role::State(1), Decoded::Joints(vec![]));
        r.push(s + 8, s + 10, Role::State(1), Decoded::Joints(vec![]));
        assert!(drain_ready(&mut r).is_empty());
        r.push(
            2 * s + 70,
            2 * s + 70,
            Role::State(1),
            Decoded::Joints(vec![]),
        );
        assert_eq!(drain_ready(&mut r), [s + 8, s + 65]);
        let rest: Vec<u64> = std::iter::from_fn(|| r.pop()).map(|h| h.time_ns).collect();
        assert_eq!(rest, [s + 98, 2 * s + 70]);
    }

    #[test]
    fn equal_stamps_keep_their_order_and_memory_is_bounded() {
        let mut r = Reorder::default();
        for i in 0..=MAX_HELD {
            r.push(u64::MAX - 1, 0, Role::State(i % 3), Decoded::Joints(vec![]));
        }
        // Stamps far ahead of the log clock: the buffer hands on its earliest once it is full.
        let first = r.pop_ready().expect("over the cap");
        assert_eq!(first.role, Role::State(0));
        assert!(r.pop_ready().is_none());
        assert_eq!(r.pop().unwrap().role, Role::State(1));
    }
}
