//! `GoalGaussianDiffusion`: cosine schedule, v-prediction, min-SNR loss, DDPM and DDIM sampling with CFG.
