method: ddpg
family: ddpg
observation:
- image
- lidar
method_settings:
  precision: fp32
  gamma: 0.99
  normalize_reward: true
  caps_temporal: 0.1
  caps_spatial: 0.1
  caps_spatial_sigma: 0.05
  learning_rate: 0.0001
  buffer_size: null
  buffer_memory_gb: 4.0
  learning_starts: 2000
  batch_size: 128
  tau: 0.01
  train_freq: 4
  gradient_steps: 1
  action_noise_std: 0.5
  action_noise_final_std: 0.1
  n_steps: 3
  encoder: critic
  pre_tanh_penalty: 0.01
seed: 1
steps: 100000
budget: standard
captioner: null
n_envs: 1
device: cpu
evaluation:
  trials: 100
  checkpoint_trials: 20
  seed_base: 1000000
  start: random
  deterministic: true
scenario_source: /work/main/scenarios/curved-traffic.yaml
scenario:
  name: curved-traffic
  description: The reference task. Two lanes, left and right curves of 35-80 m radius,
    8 IDM vehicles.
  road:
    lanes: 2
    lane_width_m: 4.0
    guardrails: false
    shoulder_m: 1.5
    speed_limit_kmh: 30.0
    segments:
    - straight:
        length_m: 40.0
      arc: null
    - straight: null
      arc:
        radius_m: 60.0
        angle_deg: 90.0
        direction: left
    - straight:
        length_m: 30.0
      arc: null
    - straight: null
      arc:
        radius_m: 35.0
        angle_deg: 120.0
        direction: right
    - straight:
        length_m: 30.0
      arc: null
    - straight: null
      arc:
        radius_m: 80.0
        angle_deg: 60.0
        direction: left
    - straight:
        length_m: 60.0
      arc: null
  traffic:
    vehicles: 8
    speed_kmh:
    - 15.0
    - 25.0
    behavior: idm
    lane_changes: false
  ego:
    speed_kmh: 15.0
    start: cyclic
    lane: null
    max_speed_kmh: 30.0
    max_steering_rad: 0.8
  episode:
    duration_s: 60.0
    policy_hz: 10
    simulation_hz: 10
  conditions:
    lighting: day
    weather: clear
    marking_wear: 0.0
  camera:
    view: bev
    width_px: 64
    height_px: 64
    m_per_px: 0.44999999999999996
    ego_row_fraction: 0.8
    height_m: 1.3
    pitch_deg: 5.0
    fov_deg: 90.0
  lidar:
    beams: 180
    fov_deg: 180.0
    range_m: 80.0
  lane_detector:
    ema_alpha: 0.2
  pid:
    kp: 0.4
    ki: 0.05
    kd: 0.1
    i_max: 1.0
    u_max: 0.8
    source: estimated
    speed_target_kmh: null
  reward:
    variant: hybrid
    w_lane: 0.3
    w_speed: 0.2
    w_lidar: 0.3
    w_center: 0.2
    d_lane_m: 2.127659574468085
    d_clip_m: 1.702127659574468
    k_center: 2.5
    v_target_kmh: 20.0
    d_mid_m: 8.0
    d_low_m: 4.0
    d_crit_m: 2.8
    b1: 5.0
    b2: 10.0
    b3: 2.0
    r_bonus: 5.0
    bonus_ranges_m:
    - - 3.0
      - 4.0
    - - 8.0
      - 10.0
    lidar_scale: 10.0
    r_clip: 1.0
    r_fail: 3.0
    headway: null
  termination:
    d_reset_m: 1.8085106382978724
    d_fail_m: 2.0
    fail_repeats: 3
    stall_speed_kmh: 3.0
    stall_s: 5.0
  semantic:
    captioner: template
    model: Salesforce/blip-image-captioning-base
    prompt: ''
    max_new_tokens: 20
    encoding: tokens
    length: 32
    every_k_steps: 10
    cache_size: 256
    device: auto
    safety_scorer: template
    safety_model: Salesforce/blip-itm-base-coco
    mirror: true
  family: null
command:
- lkbench
- run
- --method
- ddpg
- --scenario
- curved-traffic
- --budget
- standard
- --seed
- '1'
- --out
- results/driving-quality/runs-caps-ddpg/curved-traffic__ddpg__seed1
- --trials
- '100'
- --set
- precision=fp32
- --set
- caps_temporal=0.1
- --set
- caps_spatial=0.1
versions:
  python: 3.11.7
  lkbench: 0.1.0
  torch: 2.13.0+cpu
  stable-baselines3: 2.9.2
  highway-env: 1.12.1
  gymnasium: 1.4.0
  numpy: 2.4.6
  transformers: 5.27.1
  opencv-python-headless: 5.1.0.95
machine:
  platform: Linux-7.3.0-fc-v793-x86_64-with-glibc2.36
  processor: AMD EPYC
  kernels: AVX512
  native_bf16: true
  cpus: 2
  torch_threads: 1
