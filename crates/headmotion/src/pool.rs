//! A small pool of persistent worker threads for [`crate::Crowd`]: the shards of a crowd step on the
//! same threads every frame instead of threads spawned per step (a spawn costs tens of microseconds,
//! about as much as a 64-character step's share of work).
//!
//! Each worker owns a job channel; [`Pool::run`] hands worker `k` the job `k + 1` (the calling thread
//! runs job 0 and every job without a worker) and returns only when all jobs have finished, so the
//! borrowed data the jobs point into outlives them, as with [`std::thread::scope`]. A panic in any job
//! is re-raised on the calling thread after every other job has finished. A worker that cannot be
//! started is counted ([`Pool::refused`]) and its jobs run on the calling thread: fewer threads, the
//! same results.

use std::any::Any;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Mutex;
use std::thread::JoinHandle;

/// A job: a pointer to a closure that lives on the stack of [`Pool::run`]'s caller until the job's
/// completion has been received.
struct Job(*const (dyn Fn() + Sync));

// SAFETY: the closure is `Sync` (shared by reference with one worker) and `Pool::run` keeps it alive
// and unmoved until the worker has reported its completion.
unsafe impl Send for Job {}

type Done = Result<(), Box<dyn Any + Send>>;

struct Worker {
    jobs: Sender<Job>,
    /// In a lock only so the pool (and a crowd) stays `Sync`; `run` holds `&mut self` anyway.
    done: Mutex<Receiver<Done>>,
    handle: Option<JoinHandle<()>>,
}

/// Persistent worker threads (see the module docs).
pub(crate) struct Pool {
    workers: Vec<Worker>,
    refused: usize,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("workers", &self.workers.len())
            .field("refused", &self.refused)
            .finish()
    }
}

impl Pool {
    /// A pool of up to `n` workers. A worker the OS refuses to start is counted in
    /// [`Pool::refused`], never a panic.
    pub(crate) fn new(n: usize) -> Pool {
        Pool::with_spawner(n, |name, f| std::thread::Builder::new().name(name).spawn(f))
    }

    /// [`Pool::new`] with the thread spawner given (tests refuse some spawns).
    pub(crate) fn with_spawner(
        n: usize,
        mut spawn: impl FnMut(String, Box<dyn FnOnce() + Send>) -> std::io::Result<JoinHandle<()>>,
    ) -> Pool {
        let mut workers = Vec::with_capacity(n);
        let mut refused = 0;
        for k in 0..n {
            let (jobs, inbox) = channel::<Job>();
            let (report, done) = channel::<Done>();
            let body = Box::new(move || {
                while let Ok(Job(f)) = inbox.recv() {
                    // SAFETY: `Pool::run` keeps the closure alive until it receives this report.
                    let r = catch_unwind(AssertUnwindSafe(|| unsafe { (*f)() }));
                    if report.send(r).is_err() {
                        break;
                    }
                }
            });
            match spawn(format!("headmotion-crowd-{}", k + 1), body) {
                Ok(h) => workers.push(Worker {
                    jobs,
                    done: Mutex::new(done),
                    handle: Some(h),
                }),
                Err(_) => refused += 1,
            }
        }
        Pool { workers, refused }
    }

    /// Workers running.
    #[cfg(test)]
    pub(crate) fn workers(&self) -> usize {
        self.workers.len()
    }

    /// Workers the OS refused to start.
    pub(crate) fn refused(&self) -> usize {
        self.refused
    }

    /// Runs `job(i)` for `i in 0..n`: `i >= 1` on worker `i - 1` where it exists, the rest (and job 0)
    /// on the calling thread; returns when all have finished. Re-raises the first panic of any job
    /// after every job has finished.
    pub(crate) fn run(&mut self, n: usize, job: &(dyn Fn(usize) + Sync)) {
        let mut sent = Vec::with_capacity(self.workers.len());
        // one closure per worker job, alive on this stack frame until its completion is received
        let closures: Vec<Box<dyn Fn() + Sync + '_>> = (1..n)
            .take(self.workers.len())
            .map(|i| Box::new(move || job(i)) as Box<dyn Fn() + Sync + '_>)
            .collect();
        let mut local = Vec::new();
        for (k, f) in closures.iter().enumerate() {
            let ptr: *const (dyn Fn() + Sync + '_) = &**f;
            // SAFETY: only the lifetime is erased; the closure outlives the job (see `Job`).
            let ptr: *const (dyn Fn() + Sync) = unsafe { std::mem::transmute(ptr) };
            if self.workers[k].jobs.send(Job(ptr)).is_ok() {
                sent.push(k);
            } else {
                local.push(k + 1); // the worker is gone: its job runs here
            }
        }
        let mut panic = catch_unwind(AssertUnwindSafe(|| {
            job(0);
            for &i in &local {
                job(i);
            }
            for i in (1 + self.workers.len())..n {
                job(i);
            }
        }))
        .err();
        for k in sent {
            // a worker that died mid-job cannot report: its `report` sender is dropped and `recv`
            // returns, so this never waits forever
            let done = self.workers[k]
                .done
                .get_mut()
                .unwrap_or_else(|e| e.into_inner());
            match done.recv() {
                Ok(Ok(())) => {}
                Ok(Err(p)) => panic = panic.or(Some(p)),
                Err(_) => {
                    panic = panic.or(Some(Box::new("a crowd worker thread died mid-step")));
                }
            }
        }
        drop(closures);
        if let Some(p) = panic {
            resume_unwind(p);
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        for w in &mut self.workers {
            // closing the job channel ends the worker's loop
            let (dead, _) = channel();
            drop(std::mem::replace(&mut w.jobs, dead));
        }
        for w in &mut self.workers {
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn the_pool_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Pool>();
    }

    #[test]
    fn every_job_runs_once_per_call_on_persistent_workers() {
        let mut pool = Pool::new(3);
        assert_eq!((pool.workers(), pool.refused()), (3, 0));
        let hits: Vec<AtomicUsize> = (0..6).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..100 {
            pool.run(6, &|i| {
                hits[i].fetch_add(1, Ordering::Relaxed);
            });
        }
        assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 100));
    }

    #[test]
    fn refused_spawns_are_counted_and_their_jobs_run_here() {
        let mut calls = 0;
        let mut pool = Pool::with_spawner(3, |name, f| {
            calls += 1;
            if calls == 2 {
                Err(std::io::Error::other("refused"))
            } else {
                std::thread::Builder::new().name(name).spawn(f)
            }
        });
        assert_eq!((pool.workers(), pool.refused()), (2, 1));
        let hits: Vec<AtomicUsize> = (0..4).map(|_| AtomicUsize::new(0)).collect();
        pool.run(4, &|i| {
            hits[i].fetch_add(1, Ordering::Relaxed);
        });
        assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
    }

    #[test]
    fn a_panicking_job_is_re_raised_after_all_jobs_finish_and_the_pool_survives() {
        let mut pool = Pool::new(2);
        let finished = AtomicUsize::new(0);
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.run(3, &|i| {
                if i == 1 {
                    panic!("job 1 fails");
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
                finished.fetch_add(1, Ordering::Relaxed);
            })
        }));
        assert!(r.is_err());
        assert_eq!(
            finished.load(Ordering::Relaxed),
            2,
            "the other jobs finished first"
        );
        let again = AtomicUsize::new(0);
        pool.run(3, &|_| {
            again.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(again.load(Ordering::Relaxed), 3);
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// `cargo test -p headmotion --lib pool::timing -- --ignored --nocapture`: the round trip of one
    /// empty job on a worker (what a crowd step pays per shard beyond its work).
    #[test]
    #[ignore]
    fn round_trip_of_an_empty_job() {
        let mut pool = Pool::new(1);
        let mut t = Vec::new();
        for _ in 0..2000 {
            let t0 = std::time::Instant::now();
            pool.run(2, &|_| {});
            t.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        t.sort_by(f64::total_cmp);
        eprintln!(
            "round trip: median {:.1} us, p90 {:.1} us",
            t[1000], t[1800]
        );
        let mut t = Vec::new();
        for _ in 0..200 {
            let t0 = std::time::Instant::now();
            pool.run(2, &|_| {});
            t.push(t0.elapsed().as_secs_f64() * 1e6);
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        t.sort_by(f64::total_cmp);
        eprintln!(
            "after 5 ms idle: median {:.1} us, p90 {:.1} us",
            t[100], t[180]
        );
    }
}
