//! The operator's abort, as a switch armed per job: the runner arms one when it starts a job
//! and waits on it with the job's other events; `abort` fires the one armed now. An abort
//! with no job running fires nothing, so it cannot carry over to the next job.

use std::sync::Mutex;

use tokio::sync::watch;

/// The job armed now and the sending end of its switch.
#[derive(Default)]
pub struct Aborts {
    armed: Mutex<Option<(u64, watch::Sender<bool>)>>,
}

impl Aborts {
    /// Arms a fresh switch for job `id` (replacing any other: one job runs at a time).
    pub fn arm(&self, id: u64) -> AbortSignal {
        let (tx, rx) = watch::channel(false);
        if let Ok(mut armed) = self.armed.lock() {
            *armed = Some((id, tx));
        }
        AbortSignal(rx)
    }

    /// Removes job `id`'s switch once the job has ended.
    pub fn disarm(&self, id: u64) {
        if let Ok(mut armed) = self.armed.lock() {
            if armed.as_ref().is_some_and(|(j, _)| *j == id) {
                *armed = None;
            }
        }
    }

    /// Aborts the job armed now; returns its id.
    pub fn fire(&self) -> Option<u64> {
        let armed = self.armed.lock().ok()?;
        let (id, tx) = armed.as_ref()?;
        tx.send_replace(true);
        Some(*id)
    }
}

/// One job's side of the switch.
pub struct AbortSignal(watch::Receiver<bool>);

impl AbortSignal {
    pub fn is_set(&self) -> bool {
        *self.0.borrow()
    }

    /// Returns once the job is aborted (never, if its switch is dropped unfired).
    pub async fn fired(&mut self) {
        if self.0.wait_for(|set| *set).await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn an_abort_reaches_only_the_job_armed_now() {
        let aborts = Aborts::default();
        assert_eq!(aborts.fire(), None, "nothing armed");
        let first = aborts.arm(1);
        aborts.disarm(1);
        assert_eq!(aborts.fire(), None);
        assert!(
            !first.is_set(),
            "an abort after the job ended is not about it"
        );
        let mut second = aborts.arm(2);
        // Disarming another job's id leaves this one armed.
        aborts.disarm(1);
        assert_eq!(aborts.fire(), Some(2));
        assert!(second.is_set());
        second.fired().await;
    }
}
