//! Real-time scheduling of the control thread on the cell PC (Linux): SCHED_FIFO at a
//! configured priority, all memory locked (`mlockall`), optionally pinned to one core, and an
//! absolute-deadline sleep on CLOCK_MONOTONIC for paced loops. Each setting that the process is
//! not allowed (no `CAP_SYS_NICE` / `RLIMIT_RTPRIO`, no `RLIMIT_MEMLOCK`) is reported and the
//! thread runs on without it: the simulated cell and CI need no privileges.

pub use controller::cell_config::RealtimeSection as RealtimeConfig;

/// What [`apply`] managed: each requested setting's outcome (`None`: not requested).
#[derive(Debug)]
pub struct Applied {
    pub fifo: Option<std::io::Result<()>>,
    pub locked: Option<std::io::Result<()>>,
    pub pinned: Option<std::io::Result<()>>,
}

impl Applied {
    /// Every requested setting took effect.
    pub fn all_ok(&self) -> bool {
        [&self.fifo, &self.locked, &self.pinned]
            .iter()
            .all(|r| r.as_ref().is_none_or(|r| r.is_ok()))
    }

    /// One line per refused setting, with what would grant it.
    pub fn refusals(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(Err(e)) = &self.fifo {
            out.push(format!(
                "SCHED_FIFO refused ({e}): grant LimitRTPRIO (systemd) or CAP_SYS_NICE"
            ));
        }
        if let Some(Err(e)) = &self.locked {
            out.push(format!(
                "mlockall refused ({e}): grant LimitMEMLOCK=infinity (systemd) or CAP_IPC_LOCK"
            ));
        }
        if let Some(Err(e)) = &self.pinned {
            out.push(format!("pinning to a CPU refused ({e})"));
        }
        out
    }
}

/// Applies `cfg` to the calling thread (and, for `lock_memory`, the process). Refusals are
/// logged once as warnings and returned; the thread runs on without them.
pub fn apply(cfg: &RealtimeConfig) -> Applied {
    let applied = Applied {
        locked: cfg.lock_memory.then(lock_all_memory),
        pinned: cfg.cpu.map(pin_to_cpu),
        fifo: cfg.priority.map(|p| set_fifo(i32::from(p))),
    };
    for why in applied.refusals() {
        log::warn!("realtime: {why}; running on without it");
    }
    if cfg.priority.is_some() && applied.fifo.as_ref().is_some_and(|r| r.is_ok()) {
        log::info!(
            "realtime: control thread under SCHED_FIFO {:?}",
            cfg.priority
        );
    }
    applied
}

fn last_os_error_unless(rc: libc::c_int) -> std::io::Result<()> {
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// SCHED_FIFO at `priority` for the calling thread.
pub fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread, always valid; `param` is a live,
    // initialised sched_param that the call only reads.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        // pthread_* return the error number instead of setting errno.
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// Back to the normal policy for the calling thread.
pub fn set_normal() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in `set_fifo`.
    let rc =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// The calling thread's scheduling policy is SCHED_FIFO.
pub fn is_fifo() -> bool {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both out-pointers point at live locals of the right types.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    rc == 0 && policy == libc::SCHED_FIFO
}

fn lock_all_memory() -> std::io::Result<()> {
    // SAFETY: mlockall takes flags only and touches no memory of ours.
    last_os_error_unless(unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) })
}

fn pin_to_cpu(cpu: usize) -> std::io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(std::io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: an all-zero cpu_set_t is the empty set; CPU_SET writes inside it (cpu is below
    // CPU_SETSIZE, checked above); sched_setaffinity(0, ..) reads the set for the calling
    // thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        last_os_error_unless(libc::sched_setaffinity(
            0,
            std::mem::size_of::<libc::cpu_set_t>(),
            &set,
        ))
    }
}

/// Nanoseconds on CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a live timespec the call writes; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `deadline_ns` (absolute: no drift from the time spent
/// between deadlines). Returns at once for a deadline already past.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a live, valid timespec (nanoseconds below 10^9); the remainder
        // pointer may be null for TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // Interrupted by a signal: sleep on to the same deadline.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Waits until CLOCK_MONOTONIC reads `deadline_ns`: sleeps to `spin_ns` before it, then
/// spins (0: sleeps all the way). The spin trades that much CPU each period for a wake-up that
/// does not wait on the kernel's timer path (nor, on a virtual machine, on the hypervisor
/// waking an idle vCPU).
pub fn wait_until_ns(deadline_ns: u64, spin_ns: u64) {
    if spin_ns == 0 {
        sleep_until_ns(deadline_ns);
        return;
    }
    sleep_until_ns(deadline_ns.saturating_sub(spin_ns));
    while monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_changes_nothing() {
        let a = apply(&RealtimeConfig::default());
        assert!(a.fifo.is_none() && a.locked.is_none() && a.pinned.is_none());
        assert!(a.all_ok());
    }

    #[test]
    fn fifo_is_either_granted_and_seen_or_refused_with_a_reason() {
        // On a thread of its own, so the test harness's thread keeps its policy.
        std::thread::spawn(|| {
            let a = apply(&RealtimeConfig {
                priority: Some(10),
                ..Default::default()
            });
            match a.fifo {
                Some(Ok(())) => assert!(is_fifo()),
                Some(Err(_)) => {
                    assert!(!is_fifo());
                    assert!(a.refusals()[0].contains("LimitRTPRIO"));
                }
                None => panic!("requested"),
            }
            set_normal().unwrap();
            assert!(!is_fifo());
        })
        .join()
        .unwrap();
    }

    #[test]
    fn pinning_to_cpu_0_is_allowed_and_sleep_until_keeps_absolute_deadlines() {
        std::thread::spawn(|| {
            assert!(pin_to_cpu(0).is_ok());
            assert!(pin_to_cpu(libc::CPU_SETSIZE as usize).is_err());
            let t0 = monotonic_ns();
            for k in 1..=5u64 {
                sleep_until_ns(t0 + k * 2_000_000);
                assert!(monotonic_ns() >= t0 + k * 2_000_000);
            }
            // A deadline in the past returns at once.
            let before = monotonic_ns();
            sleep_until_ns(t0);
            assert!(monotonic_ns() - before < 1_000_000_000);
        })
        .join()
        .unwrap();
    }
}
