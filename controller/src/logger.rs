//! The logger thread: fixed-size records through a bounded queue. The control thread never
//! waits: a full queue drops the record and counts it.

use crate::record::{write_header, write_record, LogRecord};
use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use std::io::{BufWriter, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Called on the logger thread with every record before it is written (a status page's
/// figures, for one): the control thread never runs it and never waits for it.
pub type Tap = Box<dyn FnMut(&LogRecord) + Send>;

/// The control thread's end of the log.
pub struct LogSender {
    tx: Option<Sender<LogRecord>>,
    dropped: Arc<AtomicU64>,
    handle: Option<std::thread::JoinHandle<std::io::Result<u64>>>,
}

impl LogSender {
    /// Starts the logger writing `header` then every record to `w`. `capacity` records may
    /// wait in the queue.
    pub fn spawn<W: Write + Send + 'static>(
        w: W,
        header: String,
        capacity: usize,
    ) -> std::io::Result<LogSender> {
        Self::spawn_tapped(w, header, capacity, None)
    }

    /// [`LogSender::spawn`], with `tap` shown every record on the logger thread.
    pub fn spawn_tapped<W: Write + Send + 'static>(
        w: W,
        header: String,
        capacity: usize,
        tap: Option<Tap>,
    ) -> std::io::Result<LogSender> {
        let (tx, rx) = bounded::<LogRecord>(capacity.max(1));
        let handle = std::thread::Builder::new()
            .name("logger".into())
            .spawn(move || write_all(w, &header, rx, tap))?;
        Ok(LogSender {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            handle: Some(handle),
        })
    }

    /// Queues a record; never blocks.
    pub fn send(&self, r: LogRecord) {
        if let Some(tx) = &self.tx {
            if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tx.try_send(r) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Flushes and closes the log; returns the records written.
    pub fn finish(mut self) -> std::io::Result<u64> {
        self.close()
    }

    fn close(&mut self) -> std::io::Result<u64> {
        self.tx = None;
        match self.handle.take() {
            Some(h) => h
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("logger thread panicked"))),
            None => Ok(0),
        }
    }
}

impl Drop for LogSender {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

fn write_all<W: Write>(
    w: W,
    header: &str,
    rx: Receiver<LogRecord>,
    mut tap: Option<Tap>,
) -> std::io::Result<u64> {
    let mut w = BufWriter::with_capacity(1 << 16, w);
    write_header(&mut w, header)?;
    let mut n = 0;
    for r in rx {
        if let Some(t) = tap.as_mut() {
            t(&r);
        }
        write_record(&mut w, &r)?;
        n += 1;
    }
    w.flush()?;
    Ok(n)
}
