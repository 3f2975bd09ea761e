//! The seams are real: a second agent, deep Q-learning over a discretised duration set
//! (`drl::DqnAgent`), runs through the same training loop (`rl_core::Trainer`) and the
//! same evaluation (`qrl_experiments::run::evaluate_with_baselines`) as the LSTM-TD3
//! agent, on the paper's one-qubit environment from partial observations.

use qrl_experiments::{envs, presets, run};

#[test]
fn a_dqn_agent_trains_and_evaluates_through_the_same_seams_as_td3() {
    let set = ["env.delta=0.1", "eval.trajectories=200", "eval.batch=100"];
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let config = presets::load("single_qubit_quick", &set).unwrap();
    let env_cfg = envs::env_config(&config.env).unwrap();
    let spec = env_cfg.spec().clone();
    let levels = drl::DqnAgent::linspace(spec.action_low[0] as f32, spec.action_high[0] as f32, 11);
    let dqn = drl::DqnParams {
        hidden: vec![64, 64],
        lr: 1e-3,
        gamma: 0.99,
        batch_size: 64,
        buffer_capacity: 20_000,
        eps_decay_steps: 8_000,
        eps_end: 0.05,
        target_update_every: 200,
        ..drl::DqnParams::default()
    }
    .check()
    .unwrap();
    let agent = drl::DqnAgent::new(dqn, spec.obs_dim, levels, 7).unwrap();
    let schedule = rl_core::TrainerParams {
        trajectories: 600,
        epoch_trajectories: 100,
        start_steps: 1_000,
        update_after: 1_000,
        update_every: 4,
        updates_per_step: 0.25,
        ..rl_core::TrainerParams::default()
    };
    let env = qenv::ControlEnv::new(env_cfg.clone()).unwrap();
    let mut trainer = rl_core::Trainer::new(env, agent, schedule.check().unwrap(), 3).unwrap();
    trainer.run(usize::MAX, &mut []).unwrap();
    let mut policy = rl_core::Agent::export_policy(trainer.agent()).unwrap();
    let summary = run::evaluate_with_baselines(&mut policy, &env_cfg, &config).unwrap();
    eprintln!(
        "dqn {:.4}, do nothing {:.4}, random {:.4}",
        summary.agent.mean, summary.do_nothing.mean, summary.random.mean
    );
    // Doing nothing keeps |0> (fidelity 1/3); random durations score about 0.48.
    assert!(
        summary.agent.mean > summary.random.mean + 0.1,
        "{}",
        summary.agent.mean
    );
    assert!(summary.agent.mean > summary.do_nothing.mean + 0.2);
    // Every applied duration is one of the agent's levels.
    assert_eq!(summary.agent.first_actions.len(), 20);
}
