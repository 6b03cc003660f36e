//! The typed, non-blocking subscriber and the sample it hands out.
use core::ops::Deref;

use iceoryx2::port::ReceiveError;

use crate::{IpcError, Message, ServiceKind};

/// A typed, non-blocking subscriber.
#[derive(Debug)]
pub struct Subscriber<T: Message> {
    inner: iceoryx2::port::subscriber::Subscriber<ServiceKind, T, ()>,
}

/// A received sample, read in place from shared memory; derefs to the message. Dropping it
/// returns the memory to the publisher, so do not hold more than
/// [`ServicesConfig::subscriber_max_borrowed`](crate::ServicesConfig::subscriber_max_borrowed) at once.
#[derive(Debug)]
pub struct Received<T: Message> {
    sample: iceoryx2::sample::Sample<ServiceKind, T, ()>,
}

impl<T: Message> Deref for Received<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> Subscriber<T> {
    pub(crate) fn new(inner: iceoryx2::port::subscriber::Subscriber<ServiceKind, T, ()>) -> Self {
        Self { inner }
    }

    /// The oldest pending sample, or `None`. Never blocks, allocates nothing.
    pub fn try_receive(&self) -> Result<Option<Received<T>>, IpcError> {
        Ok(self.inner.receive().map_err(IpcError::Receive)?.map(|sample| Received { sample }))
    }

    /// Drain the queue and return the newest pending sample (older ones are released), plus
    /// the number of older samples skipped. Never blocks, allocates nothing. Use it once per
    /// tick when only the freshest message matters.
    pub fn try_receive_latest(&self) -> Result<(Option<Received<T>>, usize), IpcError> {
        let mut latest = None;
        let mut skipped = 0usize;
        while let Some(s) = self.try_receive()? {
            if latest.replace(s).is_some() {
                skipped += 1;
            }
        }
        Ok((latest, skipped))
    }

    /// Whether a sample is pending.
    pub fn has_samples(&self) -> Result<bool, IpcError> {
        self.inner.has_samples().map_err(|e| IpcError::Receive(ReceiveError::ConnectionFailure(e)))
    }
}
