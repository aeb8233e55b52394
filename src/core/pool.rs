//! A pool of per-thread scratch buffers: a call takes one (or makes one if all are in
//! use) and gives it back, so that after warm-up the per-frame paths allocate nothing.

use std::sync::Mutex;

pub struct Pool<T> {
    items: Mutex<Vec<T>>,
}

impl<T> Default for Pool<T> {
    fn default() -> Self {
        Pool { items: Mutex::new(Vec::new()) }
    }
}

impl<T> Pool<T> {
    /// `with`, for scratch whose making can fail (a large allocation refused).
    pub fn try_with<R>(
        &self,
        make: impl FnOnce() -> crate::core::error::Result<T>,
        work: impl FnOnce(&mut T) -> crate::core::error::Result<R>,
    ) -> crate::core::error::Result<R> {
        let taken = self.items.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let mut item = match taken {
            Some(item) => item,
            None => make()?,
        };
        let result = work(&mut item);
        self.items.lock().unwrap_or_else(|e| e.into_inner()).push(item);
        result
    }

    /// Runs `work` on a pooled item, made by `make` when none is free.
    pub fn with<R>(&self, make: impl FnOnce() -> T, work: impl FnOnce(&mut T) -> R) -> R {
        let taken = self.items.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let mut item = taken.unwrap_or_else(make);
        let result = work(&mut item);
        self.items.lock().unwrap_or_else(|e| e.into_inner()).push(item);
        result
    }
}
