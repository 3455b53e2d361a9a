# EncoderConfig (admitdiff.models.config): ResNet-18 per camera (GroupNorm), 3-layer MLP for low-dim obs.
image_shape: [3, 96, 96]     # stored camera image (C, H, W), uint8
crop_shape: [84, 84]         # random crop in training, center crop in eval
lowdim_hidden_dim: 256
lowdim_feature_dim: 128
channels_per_group: 16
