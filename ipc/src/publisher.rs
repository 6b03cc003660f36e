//! The typed publisher: zero-copy publish into a sample loaned ahead of time.
use core::fmt::Debug;

use crate::{IpcError, Message, ServiceKind};

/// Why [`Publisher::publish_with`] did not send.
#[derive(Debug, thiserror::Error)]
pub enum PublishError<E> {
    /// The fill closure refused; the loaned sample was returned unsent.
    #[error("sample not sent: {0}")]
    Rejected(E),
    /// Loan or send failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// A typed publisher. Not `Send` (iceoryx2 `ipc::Service` ports are single-threaded).
///
/// ## Loan-ahead
/// The publisher keeps the sample for its *next* message loaned and zeroed in advance: one is
/// loaned when the publisher is created, and after every [`Publisher::publish_with`] the next
/// one is loaned and zeroed before it returns ([`Publisher::send_copy`] overwrites a whole
/// sample anyway and loans as it sends). Publishing then starts on memory this core already owns, so the
/// two costs that otherwise sit between "the message is ready" and "the subscriber has it" leave
/// that path: the loan itself (it reclaims the samples subscribers returned, cache lines another
/// core wrote last) and the first write to each cache line of the sample (a read-for-ownership
/// that must invalidate the copies the subscriber's core kept from reading it last time: about
/// 0.6 µs for an [`ActionChunk`](crate::ActionChunk) between two cores of the project's VM). The loan and the zeroing
/// still happen, once per message, just after the previous send rather than inside the next.
/// The spare is one of the publisher's loans (iceoryx2's `max_loaned_samples`, 2 by default;
/// the data segment is sized for them), invisible to subscribers.
///
/// After a send, the sample's cache lines are pushed towards the shared last-level cache
/// (`cldemote` on x86-64, a no-op hint on processors without it), so the subscriber's core reads
/// them from there instead of snooping this core's private caches.
///
/// Together, on the project's 2-core VM (`bench-ipc`, a receiver that reads the whole chunk):
/// chunk hand-off p50 about 2.0 → 1.2 µs. The price is paid after the send: `publish_with`
/// returns about 1 µs later than it did (the next loan and its zeroing), off the hand-off path.
///
/// # Example
/// ```rust
/// use corridor_ipc::{Observation, PublishError, Services};
///
/// let prefix = format!("doc-publisher-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns());
/// let services = Services::builder().prefix(prefix).open()?;
/// let publisher = services.observation_publisher()?;
/// let subscriber = services.observation_subscriber()?;
///
/// // A fill that fails sends nothing: no half-written message reaches a subscriber.
/// let r = publisher.publish_with(|_: &mut Observation| Err("inference failed"));
/// assert!(matches!(r, Err(PublishError::Rejected("inference failed"))));
/// assert!(subscriber.try_receive()?.is_none());
///
/// // `send_copy` sends a whole message at once.
/// let mut obs = Observation::zeroed();
/// obs.seq = 1;
/// assert_eq!(publisher.send_copy(&obs)?, 1);
/// let received = subscriber.try_receive()?.ok_or("nothing received")?;
/// assert_eq!(received.seq, 1); // read in place: `Received` derefs to the message
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Publisher<T: Message> {
    /// The next sample: loaned, zero-initialised, not sent. `None` only when loaning ahead
    /// failed (then the next publish loans, and reports the error if it fails again).
    spare: core::cell::Cell<Option<iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>>>,
    inner: iceoryx2::port::publisher::Publisher<ServiceKind, T, ()>,
    /// Notified after every send (the observation publisher: [`crate::wake`]).
    wake: Option<iceoryx2::port::notifier::Notifier<ServiceKind>>,
    /// Notifications that failed.
    wake_errors: core::cell::Cell<u64>,
}

impl<T: Message> Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let spare = self.spare.take();
        let armed = spare.is_some();
        self.spare.set(spare);
        f.debug_struct("Publisher").field("inner", &self.inner).field("spare_loaned", &armed).field("wakes", &self.wake.is_some()).finish()
    }
}

/// Pushes the cache lines of `len` bytes at `p` out of this core's private caches towards the
/// shared last-level cache, where another core finds them sooner (x86-64 `cldemote`: a hint
/// that changes no data; processors without it execute its encoding as a no-op). `p..p + len`
/// must be mapped (the callers pass a sample of a live publisher).
#[inline]
fn demote(p: *const u8, len: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let mut a = p as usize & !63;
        let end = p as usize + len;
        while a < end {
            // SAFETY: `cldemote` only hints where a cache line should live: it changes no memory
            // and no register or flag, and on processors that lack it its encoding is a no-op.
            // `a` lies in a line of `p..p + len`, which the caller keeps mapped.
            unsafe { core::arch::asm!("cldemote [{0}]", in(reg) a, options(nostack, preserves_flags, readonly)) };
            a += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (p, len);
}

impl<T: Message> Publisher<T> {
    pub(crate) fn new(inner: iceoryx2::port::publisher::Publisher<ServiceKind, T, ()>) -> Self {
        let p = Self { spare: core::cell::Cell::new(None), inner, wake: None, wake_errors: core::cell::Cell::new(0) };
        p.loan_ahead();
        p
    }

    /// Notify `wake` after every send from now on.
    pub(crate) fn with_wake(mut self, wake: iceoryx2::port::notifier::Notifier<ServiceKind>) -> Self {
        self.wake = Some(wake);
        self
    }

    /// Wake-up notifications that failed (see [`crate::wake`]); the messages themselves were
    /// sent. Always 0 for a publisher that notifies nobody.
    pub fn wake_errors(&self) -> u64 {
        self.wake_errors.get()
    }

    /// Loan and zero the next sample, unless one is waiting. A failure is not an error here:
    /// the next publish loans again and reports it.
    fn loan_ahead(&self) {
        let spare = self.spare.take();
        self.spare.set(spare.or_else(|| self.inner.loan_uninit().ok().map(|s| s.write_payload(T::ZEROED))));
    }

    /// The zero-initialised sample to publish next: the spare, or a fresh loan.
    fn take_sample(&self) -> Result<iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>, IpcError> {
        match self.spare.take() {
            Some(s) => Ok(s),
            None => Ok(self.inner.loan_uninit().map_err(IpcError::Loan)?.write_payload(T::ZEROED)),
        }
    }

    /// Send `sample`, wake the listeners (if this publisher has a notifier) and demote the
    /// sample's lines (still mapped: the publisher's data segment lives as long as the
    /// publisher). The notification goes after the send, so a woken listener finds the message.
    fn send_sample(&self, sample: iceoryx2::sample_mut::SampleMut<ServiceKind, T, ()>) -> Result<usize, IpcError> {
        let p = sample.payload() as *const T as *const u8;
        let r = sample.send().map_err(IpcError::Send);
        if let (Ok(_), Some(n)) = (&r, &self.wake) {
            // Never fatal: a listener that misses a wake-up finds the message at its timeout.
            if n.notify().is_err() {
                self.wake_errors.set(self.wake_errors.get() + 1);
            }
        }
        demote(p, core::mem::size_of::<T>());
        r
    }

    /// Zero-copy publish: takes a zero-initialised sample in shared memory (loaned ahead, see
    /// [Loan-ahead](Publisher#loan-ahead)), lets `fill` write the message directly there, and
    /// sends it only if `fill` returns `Ok`. On `Err` nothing is sent (so a failed inference or
    /// validation never reaches a subscriber; the sample is zeroed again and kept for the next
    /// publish). Returns the number of subscribers reached. Allocates nothing.
    pub fn publish_with<E>(&self, fill: impl FnOnce(&mut T) -> Result<(), E>) -> Result<usize, PublishError<E>> {
        // All corridor messages are plain numbers and arrays: zero is a valid value for every
        // field, so `fill` edits a fully initialised message.
        let mut sample = self.take_sample()?;
        match fill(sample.payload_mut()) {
            Ok(()) => {
                let r = self.send_sample(sample);
                self.loan_ahead();
                Ok(r?)
            }
            Err(e) => {
                *sample.payload_mut() = T::ZEROED;
                self.spare.set(Some(sample));
                Err(PublishError::Rejected(e))
            }
        }
    }

    /// Copy `value` into a sample in shared memory and send it. Returns the number of
    /// subscribers reached. No loan-ahead here: the copy overwrites the whole sample anyway, so
    /// zeroing a spare after each send would be work for nothing (the executor sends its
    /// observations and telemetry this way, from its control tick).
    pub fn send_copy(&self, value: &T) -> Result<usize, IpcError> {
        let sample = match self.spare.take() {
            Some(mut s) => {
                *s.payload_mut() = *value;
                s
            }
            None => self.inner.loan_uninit().map_err(IpcError::Loan)?.write_payload(*value),
        };
        self.send_sample(sample)
    }
}
