//! The operator's inputs of a cell run from a terminal or as a service: stop and resume, set
//! from other threads (the signal handlers of `cell run --config`) and read by the control
//! thread's [`controller::hw::CellPanel`], the same for the real and the hardware-in-the-loop
//! cell.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Stop and resume flags.
#[derive(Clone, Debug, Default)]
pub struct PanelFlags {
    /// Stop: finish the move under way, stop the robot program.
    pub shutdown: Arc<AtomicBool>,
    /// Resume after a safe stop (taken once).
    pub resume: Arc<AtomicBool>,
}

impl PanelFlags {
    /// Whether a stop was asked for (it stays asked).
    pub fn shutdown(&self) -> bool {
        self.shutdown.load(Ordering::Relaxed)
    }

    /// Whether a resume was asked for since the last call (each request is taken once).
    pub fn take_resume(&self) -> bool {
        self.resume.swap(false, Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_is_taken_once_a_stop_stays() {
        let f = PanelFlags::default();
        let other = f.clone();
        assert!(!f.shutdown() && !f.take_resume());
        other.resume.store(true, Ordering::Relaxed);
        other.shutdown.store(true, Ordering::Relaxed);
        assert!(f.take_resume());
        assert!(!f.take_resume());
        assert!(f.shutdown() && f.shutdown());
    }
}
