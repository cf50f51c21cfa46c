//! Dataset reader, batch iterators: a split's episodes → fixed-size `RecordBatch`es, either shuffled (episode
//! order shuffled across shards, then a buffer of N rows sampled at random; seeded, reshuffled per epoch) for
//! training, or in dataset order for evaluation; plus a background prefetch of the next item on the caller's
//! rayon pool.

use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use arrow_array::RecordBatch;
use rand::seq::SliceRandom as _;
use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::error::{DatasetError, arrow_err};
use super::reader::{Dataset, Piece};
use crate::layout::Split;

/// Settings of a [`ShuffleLoader`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoaderConfig {
    /// Rows per batch.
    pub batch_size: usize,
    /// Rows held in the shuffle buffer before rows are drawn from it (more: better mixing, more memory).
    pub buffer_rows: usize,
    pub seed: u64,
    /// Drop the last batch of an epoch if it is short.
    pub drop_last: bool,
    /// Columns to read, in this order (all when empty).
    pub columns: Vec<String>,
}

impl LoaderConfig {
    fn validate(&self) -> Result<(), DatasetError> {
        if self.batch_size == 0 || self.buffer_rows == 0 {
            return Err(DatasetError::BadLoaderConfig {
                batch_size: self.batch_size,
                buffer_rows: self.buffer_rows,
            });
        }
        Ok(())
    }
}

/// A split's training batches; each epoch is a different, seed-determined permutation of all of its rows.
#[derive(Debug, Clone)]
pub struct ShuffleLoader {
    ds: Dataset,
    /// The split's episodes, each one piece unless it spans several row groups: the units shuffled.
    pieces: Vec<Piece>,
    rows: u64,
    cfg: LoaderConfig,
}

impl ShuffleLoader {
    pub fn new(
        ds: &Dataset,
        split: Split,
        cfg: LoaderConfig,
    ) -> Result<ShuffleLoader, DatasetError> {
        cfg.validate()?;
        Ok(ShuffleLoader {
            pieces: ds.split_pieces(split)?,
            rows: ds.split_rows(split),
            ds: ds.clone(),
            cfg,
        })
    }

    /// Batches in one epoch.
    #[must_use]
    pub fn batches_per_epoch(&self) -> usize {
        let (n, b) = (self.rows as usize, self.cfg.batch_size);
        if self.cfg.drop_last {
            n / b
        } else {
            n.div_ceil(b)
        }
    }

    /// The batches of epoch `epoch` (same seed and epoch → same batches).
    #[must_use]
    pub fn epoch(&self, epoch: u64) -> ShuffleIter {
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(epoch);
        let mut units = self.pieces.clone();
        units.shuffle(&mut rng);
        ShuffleIter {
            ds: self.ds.clone(),
            columns: self.cfg.columns.clone(),
            units: units.into_iter(),
            rng,
            buffer: Vec::new(),
            slots: Vec::new(),
            batch_size: self.cfg.batch_size,
            fill_to: self.cfg.buffer_rows.max(self.cfg.batch_size),
            drop_last: self.cfg.drop_last,
            failed: false,
        }
    }
}

/// The iterator of [`ShuffleLoader::epoch`].
pub struct ShuffleIter {
    ds: Dataset,
    columns: Vec<String>,
    units: std::vec::IntoIter<Piece>,
    rng: ChaCha8Rng,
    /// (slot, row) of each buffered row.
    buffer: Vec<(usize, usize)>,
    /// Episodes being drawn from, with the count of rows not drawn yet; freed at 0.
    slots: Vec<Option<(RecordBatch, usize)>>,
    batch_size: usize,
    fill_to: usize,
    drop_last: bool,
    failed: bool,
}

impl ShuffleIter {
    fn fill(&mut self) -> Result<(), DatasetError> {
        while self.buffer.len() < self.fill_to {
            let Some(piece) = self.units.next() else {
                break;
            };
            let cols: Vec<&str> = self.columns.iter().map(String::as_str).collect();
            let batch = self.ds.read_piece(piece, &cols)?;
            let n = batch.num_rows();
            if n == 0 {
                continue;
            }
            let slot = if let Some(free) = self.slots.iter().position(Option::is_none) {
                free
            } else {
                self.slots.push(None);
                self.slots.len() - 1
            };
            self.slots[slot] = Some((batch, n));
            self.buffer.extend((0..n).map(|r| (slot, r)));
        }
        Ok(())
    }
}

impl Iterator for ShuffleIter {
    type Item = Result<RecordBatch, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        if let Err(e) = self.fill() {
            self.failed = true;
            return Some(Err(e));
        }
        let k = self.batch_size.min(self.buffer.len());
        if k == 0 || (k < self.batch_size && self.drop_last) {
            self.buffer.clear();
            self.slots.clear();
            return None;
        }
        let mut picked = Vec::with_capacity(k);
        for _ in 0..k {
            let j = self.rng.random_range(0..self.buffer.len());
            picked.push(self.buffer.swap_remove(j));
        }
        // Gather the picked rows from the slots they live in.
        let mut local: Vec<usize> = Vec::new();
        let mut local_of = vec![usize::MAX; self.slots.len()];
        let indices: Vec<(usize, usize)> = picked
            .iter()
            .map(|&(slot, row)| {
                if local_of[slot] == usize::MAX {
                    local_of[slot] = local.len();
                    local.push(slot);
                }
                (local_of[slot], row)
            })
            .collect();
        let batches: Vec<&RecordBatch> = local
            .iter()
            .map(|&s| {
                &self.slots[s]
                    .as_ref()
                    .expect("invariant: buffered rows live in a slot")
                    .0
            })
            .collect();
        let out = arrow_select::interleave::interleave_record_batch(&batches, &indices)
            .map_err(arrow_err(self.ds.root(), None));
        for &(slot, _) in &picked {
            let s = self.slots[slot].as_mut().expect("invariant: live slot");
            s.1 -= 1;
            if s.1 == 0 {
                self.slots[slot] = None;
            }
        }
        Some(out)
    }
}

/// A split in dataset order, in batches of exactly `batch_size` rows (the last one may be short unless
/// `drop_last`), for evaluation.
pub struct OrderedIter {
    stream: super::reader::SplitStream,
    pending: Vec<RecordBatch>,
    pending_rows: usize,
    batch_size: usize,
    drop_last: bool,
}

impl OrderedIter {
    pub fn new(
        ds: &Dataset,
        split: Split,
        columns: &[&str],
        batch_size: usize,
        drop_last: bool,
    ) -> Result<OrderedIter, DatasetError> {
        if batch_size == 0 {
            return Err(DatasetError::BadLoaderConfig {
                batch_size,
                buffer_rows: 1,
            });
        }
        Ok(OrderedIter {
            stream: ds.stream(split, columns, batch_size),
            pending: Vec::new(),
            pending_rows: 0,
            batch_size,
            drop_last,
        })
    }

    fn take(&mut self, n: usize) -> Result<RecordBatch, DatasetError> {
        let schema = self.pending[0].schema();
        let all = arrow_select::concat::concat_batches(&schema, &self.pending)
            .map_err(arrow_err(std::path::Path::new("(batch)"), None))?;
        self.pending.clear();
        let rest = all.num_rows() - n;
        if rest > 0 {
            self.pending.push(all.slice(n, rest));
        }
        self.pending_rows = rest;
        Ok(all.slice(0, n))
    }
}

impl Iterator for OrderedIter {
    type Item = Result<RecordBatch, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        while self.pending_rows < self.batch_size {
            match self.stream.next() {
                Some(Ok(b)) => {
                    self.pending_rows += b.num_rows();
                    self.pending.push(b);
                }
                Some(Err(e)) => return Some(Err(e)),
                None => break,
            }
        }
        if self.pending_rows == 0 || (self.pending_rows < self.batch_size && self.drop_last) {
            return None;
        }
        let n = self.batch_size.min(self.pending_rows);
        Some(self.take(n))
    }
}

/// Produces item k + 1 on `pool` (a rayon task) while the caller works on item k.
pub struct Prefetch<'p, I: Iterator> {
    iter: Arc<Mutex<I>>,
    pool: &'p rayon::ThreadPool,
    tx: mpsc::Sender<Option<I::Item>>,
    rx: mpsc::Receiver<Option<I::Item>>,
    in_flight: bool,
}

impl<I> Prefetch<'_, I>
where
    I: Iterator + Send + 'static,
    I::Item: Send + 'static,
{
    fn launch(&mut self) {
        let (iter, tx) = (self.iter.clone(), self.tx.clone());
        self.pool.spawn(move || {
            let item = iter
                .lock()
                .expect("invariant: the producer never panics while holding the lock")
                .next();
            // The receiver may be gone (the consumer stopped early): nothing to do then.
            let _ = tx.send(item);
        });
        self.in_flight = true;
    }
}

/// Wraps `iter` so that its next item is produced on `pool` in the background.
pub fn prefetch<I>(iter: I, pool: &rayon::ThreadPool) -> Prefetch<'_, I>
where
    I: Iterator + Send + 'static,
    I::Item: Send + 'static,
{
    let (tx, rx) = mpsc::channel();
    let mut p = Prefetch {
        iter: Arc::new(Mutex::new(iter)),
        pool,
        tx,
        rx,
        in_flight: false,
    };
    p.launch();
    p
}

impl<I> Iterator for Prefetch<'_, I>
where
    I: Iterator + Send + 'static,
    I::Item: Send + 'static,
{
    type Item = I::Item;

    fn next(&mut self) -> Option<I::Item> {
        if !self.in_flight {
            return None;
        }
        let item = if rayon::current_thread_index().is_some() {
            // On a worker of a pool: blocking here could starve the task that makes the item (with one
            // thread, forever). Run pool work while waiting instead.
            loop {
                match self.rx.try_recv() {
                    Ok(item) => break item,
                    Err(mpsc::TryRecvError::Empty) => {
                        if rayon::yield_now() != Some(rayon::Yield::Executed) {
                            std::thread::yield_now();
                        }
                    }
                    Err(mpsc::TryRecvError::Disconnected) => {
                        unreachable!("invariant: the spawned task always sends")
                    }
                }
            }
        } else {
            self.rx
                .recv()
                .expect("invariant: the spawned task always sends")
        };
        self.in_flight = false;
        if item.is_some() {
            self.launch();
        }
        item
    }
}

#[cfg(test)]
mod tests {
    use super::prefetch;

    #[test]
    fn prefetch_from_inside_a_one_thread_pool_makes_progress() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let got: Vec<u32> = pool.install(|| prefetch(0..50u32, &pool).collect());
        assert_eq!(got, (0..50).collect::<Vec<_>>());
    }
}
