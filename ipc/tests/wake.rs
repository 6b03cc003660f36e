//! The observation wake-up (`{prefix}/wake`): a listener opened by another node on the prefix
//! (the policy's) is woken by every observation the executor's publisher sends, by either send
//! path, and by nothing else (telemetry, chunks); a wait with nothing sent ends at its timeout;
//! the service admits as many listeners as the observation service has subscribers.

use std::time::Duration;

use corridor::msg::{ActionChunk, Observation, Telemetry};
use corridor_ipc::{IpcError, Services};

fn unique_prefix(tag: &str) -> String {
    format!("corridor-test-{tag}-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns())
}

/// Long enough never to end a wait that a notification should end.
const WOKEN: Duration = Duration::from_secs(10);

#[test]
fn every_observation_wakes_a_listener_of_another_node_and_nothing_else_does() {
    let prefix = unique_prefix("wake");
    let executor = Services::builder().prefix(&prefix).node_name("executor").open().expect("executor services");
    let policy = Services::builder().prefix(&prefix).node_name("policy").open().expect("policy services");
    let (obs_tx, tel_tx) = (executor.observation_publisher().expect("obs pub"), executor.telemetry_publisher().expect("tel pub"));
    let chunk_tx = policy.chunk_publisher().expect("chunk pub");
    let (obs_rx, _tel_rx, _chunk_rx) = (policy.observation_subscriber().expect("obs sub"), policy.telemetry_subscriber().expect("tel sub"), executor.chunk_subscriber().expect("chunk sub"));
    let wake = policy.wake_listener().expect("listener");

    assert!(!wake.wait(Duration::from_millis(20)).expect("wait"), "nothing sent: the wait times out");

    let mut o = Observation::zeroed();
    o.seq = 1;
    obs_tx.send_copy(&o).expect("send_copy");
    assert!(wake.wait(WOKEN).expect("wait"), "send_copy woke the listener");
    assert_eq!(obs_rx.try_receive().expect("receive").map(|r| r.seq), Some(1), "and the observation was there");

    // The path a bridge relays observations by.
    obs_tx
        .publish_with(|m: &mut Observation| {
            m.seq = 2;
            Ok::<(), std::convert::Infallible>(())
        })
        .expect("publish_with");
    assert!(wake.wait(WOKEN).expect("wait"), "publish_with woke the listener");
    assert_eq!(obs_rx.try_receive().expect("receive").map(|r| r.seq), Some(2));

    // A refused fill sends nothing, so it wakes nobody.
    assert!(obs_tx.publish_with(|_: &mut Observation| Err("no")).is_err());
    tel_tx.send_copy(&Telemetry::zeroed()).expect("telemetry");
    chunk_tx.send_copy(&ActionChunk::zeroed()).expect("chunk");
    assert!(!wake.wait(Duration::from_millis(20)).expect("wait"), "no observation sent: nobody woken");
    assert_eq!(obs_tx.wake_errors(), 0);
    assert_eq!(tel_tx.wake_errors(), 0, "a publisher without a notifier counts nothing");
}

#[test]
fn the_wake_up_admits_as_many_listeners_as_the_observation_service_has_subscribers() {
    let prefix = unique_prefix("wake-max");
    let services = Services::builder().prefix(&prefix).max_subscribers(2).open().expect("services");
    let a = services.wake_listener().expect("first");
    let b = services.wake_listener().expect("second");
    assert!(matches!(services.wake_listener(), Err(IpcError::Listener(_))), "a third listener is refused");
    // Both are woken by one observation.
    let tx = services.observation_publisher().expect("obs pub");
    tx.send_copy(&Observation::zeroed()).expect("send");
    assert!(a.wait(WOKEN).expect("wait a") && b.wait(WOKEN).expect("wait b"), "each listener woken");
}
