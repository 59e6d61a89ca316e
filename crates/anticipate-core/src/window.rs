//! Sliding windows over a frame stream.

use std::collections::VecDeque;

/// A fixed-capacity window of the most recent items, oldest first.
#[derive(Debug, Clone)]
pub struct SlidingWindow<T> {
    capacity: usize,
    items: VecDeque<T>,
}

impl<T> SlidingWindow<T> {
    pub fn new(capacity: usize) -> Self {
        Self { capacity: capacity.max(1), items: VecDeque::with_capacity(capacity) }
    }
    pub fn push(&mut self, item: T) {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(item);
    }
    pub fn is_full(&self) -> bool {
        self.items.len() == self.capacity
    }
    pub fn len(&self) -> usize {
        self.items.len()
    }
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn clear(&mut self) {
        self.items.clear();
    }
    pub fn last(&self) -> Option<&T> {
        self.items.back()
    }
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &T> + DoubleEndedIterator {
        self.items.iter()
    }
}

/// Index pairs `(past, future)` of every training/evaluation window of a sequence of `len`
/// frames: past = `[t-past_len, t)`, future = `[t, t+future_len)`, sliding by one frame.
pub fn window_starts(len: usize, past_len: usize, future_len: usize) -> impl Iterator<Item = usize> {
    let last = len.checked_sub(past_len + future_len);
    (0..last.map_or(0, |l| l + 1)).map(move |s| s + past_len)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_keeps_newest() {
        let mut w = SlidingWindow::new(3);
        for i in 0..5 {
            w.push(i);
        }
        assert!(w.is_full());
        assert_eq!(w.iter().copied().collect::<Vec<_>>(), vec![2, 3, 4]);
    }

    #[test]
    fn window_starts_cover_every_split_point() {
        assert_eq!(window_starts(5, 2, 2).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(window_starts(3, 2, 2).count(), 0);
    }
}
