#include "demo_models.hpp"

#include <filesystem>

#include "pp/models/dinov2.hpp"
#include "pp/models/policy.hpp"
#include "pp/vision/preprocess.hpp"

namespace pp::launch {

std::string write_demo_encoder(const std::string& dir, unsigned seed) {
  const std::string out = dir + "/dinov2-small-demo";
  models::write_random_dinov2(out, models::dinov2_small_config(), seed);
  return out;
}

std::string write_demo_policy(const std::string& dir, const std::string& encoder_dir, int views, int cam_w, int cam_h,
                              unsigned seed) {
  const models::Dinov2Config enc = models::Dinov2Config::load(encoder_dir);
  const std::string pp_json = encoder_dir + "/preprocessor_config.json";
  const vision::PreprocessConfig pc = std::filesystem::exists(pp_json) ? vision::PreprocessConfig::from_hf(pp_json)
                                                                        : vision::PreprocessConfig::dinov2_default();
  const auto [h, w] = pc.output_size(cam_h, cam_w);
  models::PolicyConfig c;
  c.policy_id = "vqbet-demo";
  c.encoder_id = std::filesystem::path(encoder_dir).filename().string();
  c.encoder_fingerprint = 0;  // any weights of this encoder id: the demo encoder is random too
  c.obs.frames = 2;
  c.obs.views = views;
  c.obs.grid_h = h / enc.patch;
  c.obs.grid_w = w / enc.patch;
  c.obs.token_dim = enc.hidden;
  c.obs.proprio_dim = 8;
  // End-effector deltas: random outputs of order 1 become millimetres.
  c.action.dim = 7;
  c.action.chunk = 10;
  c.action.dt_s = 0.1;
  c.action.space = models::ActionSpaceKind::kEeDeltaPose;
  c.action.scale = {400, 400, 400, 100, 100, 100, 50};
  c.action.offset = {0, 0, 0, 0, 0, 0, -2};  // gripper = (n + 2) / 50: about 4 cm
  c.trunk.d_model = 256;
  c.trunk.layers = 4;
  c.trunk.heads = 4;
  c.trunk.mlp_hidden = 1024;
  c.trunk.max_positions = c.obs.frames * c.obs.tokens_per_frame();
  c.vqbet.groups = 2;
  c.vqbet.codes = 16;
  c.vqbet.latent = 128;
  c.vqbet.bin_hidden = {256, 256};
  c.vqbet.offset_hidden = {256, 256};
  c.vqbet.decoder_hidden = {128, 128};
  const std::string out = dir + "/vqbet-demo";
  models::write_random_policy(out, c, seed);
  return out;
}

}  // namespace pp::launch
