//! The monitor, the losses, the batch entry points and anchor selection allocate nothing: a
//! counting global allocator (corridor-testkit) sees zero allocations on this thread while
//! they run.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{perturb, rng, trajectory};
use corridor::batch::{anchor_loss_batch, corridor_loss_batch, select_anchors_batch, CorridorLossOut};
use corridor_testkit::{is_counting, AllocScope, CountingAlloc};
use corridor::{anchor_loss, corridor_loss, AnchorSelector, CorridorMonitor, LossConfig, MonitorConfig, Penalty, SelectionMode};

#[global_allocator]
static A: CountingAlloc = CountingAlloc::new();

#[test]
fn hot_paths_allocate_zero_bytes() {
    let mut r = rng(30);
    // inputs and workspaces prepared up front (may allocate)
    let (b, t, k) = (32, 50, 3);
    let gts: Vec<_> = (0..b).map(|_| trajectory(&mut r, t)).collect();
    let preds: Vec<_> = gts.iter().map(|g| perturb(&mut r, g, 0.003)).collect();
    let flat_gt: Vec<f32> = gts.iter().flatten().flatten().map(|&x| x as f32).collect();
    let flat_pred: Vec<f32> = preds.iter().flatten().flatten().map(|&x| x as f32).collect();
    let mut idx = vec![0i64; b * k];
    let mut err = vec![0f32; b];
    let (mut lb, mut lc) = (vec![0f32; b], vec![0f32; b]);
    let (mut gb, mut gc) = (vec![0f32; b * t * 3], vec![0f32; b * t * 3]);
    let mut la = vec![0f32; b];
    let mut ga = vec![0f32; b * k * 3];
    let tgt = vec![0.001f32; b * k * 3];
    let mut sel = AnchorSelector::new();
    let mut mon = CorridorMonitor::new(MonitorConfig { delta_ceiling: 1.0, ..MonitorConfig::default() }).unwrap();
    let mut g1 = vec![[0.0; 3]; t];
    let mut g2 = vec![[0.0; 3]; t];
    let mut g3 = vec![[0.0; 3]; k];
    let cfg = LossConfig::default();

    let scope = AllocScope::start();
    let mut sink = 0.0;
    for round in 0..200 {
        let gt = &gts[round % b];
        let s = sel.select(gt, k, SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
        let l = corridor_loss(&preds[round % b], gt, s.indices(), &cfg, Some(&mut g1), Some(&mut g2)).unwrap();
        sink += l.l_buf + l.l_cons;
        let anchors = [gt[s.indices()[0] as usize], gt[s.indices()[1] as usize], gt[s.indices()[2] as usize]];
        sink += anchor_loss(&anchors, &anchors, Penalty::default(), Some(&mut g3)).unwrap();
        // the monitor over a whole chunk, including a rejected chunk and an error path
        mon.load(gt, &anchors, 0, [0.0; 3]).unwrap();
        let mut p = [0.0; 3];
        for d in &preds[round % b] {
            p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
            sink += mon.observe(p).unwrap().increment_distance;
        }
        assert!(mon.observe(p).is_err());
        let mut far = gt.clone_from_slice_free();
        far[0] = [1.0, 1.0, 1.0];
        assert!(mon.load(&far, &anchors, 0, [0.0; 3]).is_err());
        if round % 20 == 0 {
            select_anchors_batch(&flat_gt, b, t, k, SelectionMode::Rdp { epsilon: 0.001 }, &mut sel, &mut idx, Some(&mut err)).unwrap();
            corridor_loss_batch(&flat_pred, &flat_gt, &idx, Some(&err), b, t, k, &cfg, CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: Some(&mut gb), grad_cons: Some(&mut gc) }).unwrap();
            anchor_loss_batch(&flat_pred[..b * k * 3], &tgt, b, k, Penalty::L1, &mut la, Some(&mut ga)).unwrap();
        }
    }
    let n = scope.thread();
    assert!(sink.is_finite());
    assert_eq!(n.events(), 0, "allocations on the hot paths: {n:?}");
    // and the counter is live: an allocation on this thread is seen
    assert!(is_counting());
}

/// A fixed-size copy of a chunk, so building the rejected chunk allocates nothing either.
trait FixedCopy {
    fn clone_from_slice_free(&self) -> [[f64; 3]; 50];
}
impl FixedCopy for Vec<[f64; 3]> {
    fn clone_from_slice_free(&self) -> [[f64; 3]; 50] {
        let mut out = [[0.0; 3]; 50];
        out.copy_from_slice(&self[..50]);
        out
    }
}
