# curbkit rig calibration (see data/README.md). T_base_sensor maps sensor-frame points to the base frame.
base_frame: base_link
vehicle: {length: 12.0, width: 2.55, height: 3.2, rear_overhang: 3.3}
sensors:
  camera_fl:
    type: camera
    rostopic: /camera_fl/image/compressed
    camera_model: pinhole
    distortion_model: equidistant
    intrinsics: [310.0, 310.0, 511.5, 319.5]
    distortion_coeffs: [0.05, -0.01, 0.002, -0.0005]
    resolution: [1024, 640]
    fov_deg: 190.0
    rate_hz: 2.0
    T_base_sensor:
    - [0.642787609687, -0.323744370967, 0.694272044015, 8.76]
    - [-0.766044443119, -0.271653782274, 0.58256341607, 1.1]
    - [0.0, -0.906307787037, -0.422618261741, 2.3]
    - [0.0, 0.0, 0.0, 1.0]
  camera_fr:
    type: camera
    rostopic: /camera_fr/image/compressed
    camera_model: pinhole
    distortion_model: equidistant
    intrinsics: [310.0, 310.0, 511.5, 319.5]
    distortion_coeffs: [0.05, -0.01, 0.002, -0.0005]
    resolution: [1024, 640]
    fov_deg: 190.0
    rate_hz: 2.0
    T_base_sensor:
    - [-0.642787609687, -0.323744370967, 0.694272044015, 8.76]
    - [-0.766044443119, 0.271653782274, -0.58256341607, -1.1]
    - [0.0, -0.906307787037, -0.422618261741, 2.3]
    - [0.0, 0.0, 0.0, 1.0]
  lidar_fl:
    type: lidar
    rostopic: /lidar_fl/points
    T_base_sensor:
    - [0.704416026403, -0.685541184307, -0.183932994229, 8.8]
    - [0.704416026403, 0.64338486447, 0.299756531067, 1.35]
    - [-0.087155742748, -0.340718653422, 0.936116806663, 2.6]
    - [0.0, 0.0, 0.0, 1.0]
    beam_model:
      name: VLP-32C
      vertical_angles_deg: [-25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667,
        -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333, 4.667, 7.0,
        10.333, 15.0]
      columns: 1024
      rate_hz: 10.0
      min_range: 1.0
      max_range: 100.0
      range_noise_std: 0.03
      dropout_prob: 0.02
  lidar_fr:
    type: lidar
    rostopic: /lidar_fr/points
    T_base_sensor:
    - [0.704416026403, 0.685541184307, -0.183932994229, 8.8]
    - [-0.704416026403, 0.64338486447, -0.299756531067, -1.35]
    - [-0.087155742748, 0.340718653422, 0.936116806663, 2.6]
    - [0.0, 0.0, 0.0, 1.0]
    beam_model:
      name: VLP-32C
      vertical_angles_deg: [-25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667,
        -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333, 4.667, 7.0,
        10.333, 15.0]
      columns: 1024
      rate_hz: 10.0
      min_range: 1.0
      max_range: 100.0
      range_noise_std: 0.03
      dropout_prob: 0.02
  gnss:
    type: gnss
    rostopic: /gnss/odometry
    rate_hz: 100.0
    T_base_sensor:
    - [1.0, 0.0, 0.0, 4.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 3.25]
    - [0.0, 0.0, 0.0, 1.0]
