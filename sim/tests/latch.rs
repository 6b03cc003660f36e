//! Latched means latched: a new episode (scene reset + `Executor::restart`) does not clear a
//! latch; only the operator's reset does — which the evaluation harness performs at each scene
//! when asked to (`LatchAtEpisode::OperatorReset`, `corridor-executor --reset-latch-each-episode`).
use corridor::AnchorSelector;
use corridor_executor::config::FallbackSettings;
use corridor_executor::scripted::velocity_chunk;
use corridor_executor::{Executor, ExecutorConfig, State};
use corridor_sim::drive::{begin_episode, LatchAtEpisode};
use corridor_sim::{KinematicPlant, Task};

/// An executor latched by one stale fault (latch_after = 1).
fn latched() -> (Executor<KinematicPlant>, u64) {
    let cfg = ExecutorConfig { stale_after_ms: 200.0, fallback: FallbackSettings { latch_after: 1, ..FallbackSettings::default() }, ..ExecutorConfig::default() };
    let mut now = 1_000_000_000;
    let mut ex = Executor::new(cfg, KinematicPlant::new(0.001), now).expect("executor");
    let period = ex.period_ns();
    ex.tick(now);
    let obs = *ex.observation();
    let c = velocity_chunk(&obs, 1, 50_000_000, 50, |_| [0.03, 0.0, 0.0], &mut AnchorSelector::new()).expect("chunk");
    ex.offer_chunk(&c, now).expect("accepted");
    for _ in 0..2000 {
        now += period;
        ex.tick(now);
    }
    assert_eq!(ex.state(), State::Latched, "one stale fault latches with latch_after = 1");
    (ex, now)
}

#[test]
fn a_new_episode_keeps_a_latch_until_the_operator_resets_it() {
    let (mut ex, now) = latched();
    begin_episode(&mut ex, Task::Reach, 1, now, LatchAtEpisode::Keep).expect("scene");
    assert_eq!(ex.state(), State::Latched, "a new scene does not clear a latch");
    ex.tick(now + 1_000_000);
    let obs = *ex.observation();
    let c = velocity_chunk(&obs, 2, 50_000_000, 50, |_| [0.03, 0.0, 0.0], &mut AnchorSelector::new()).expect("chunk");
    assert!(ex.offer_chunk(&c, now + 2_000_000).is_err(), "chunks are refused while latched");
    ex.reset_latch(now + 2_000_000);
    assert_eq!(ex.state(), State::Holding, "the operator's reset clears it");
}

#[test]
fn the_evaluation_harness_resets_as_the_operator_when_asked() {
    let (mut ex, now) = latched();
    begin_episode(&mut ex, Task::Reach, 1, now, LatchAtEpisode::OperatorReset).expect("scene");
    assert_eq!(ex.state(), State::Idle);
}
