#pragma once
// Private to pp::models: the policy checkpoint's key names, in one place.
// PolicyConfig::tensors() (the shapes: what the loader checks and
// write_random_policy writes) and the trunk and heads (what they take at
// load) both spell them from here. docs/POLICY_CHECKPOINT.md documents
// them; tools/patch_policy/model.py's state_dict has the same names.

#include <cstdint>
#include <string>

namespace pp::models::keys {

// trunk
inline constexpr const char* kCompressConv = "trunk.compress.conv";
inline constexpr const char* kTrunkInput = "trunk.input";
inline constexpr const char* kTrunkPos = "trunk.pos_embed";
inline std::string trunk_block(int64_t l) { return "trunk.blocks." + std::to_string(l); }
// ... + one of these
inline constexpr const char* kLn1 = ".ln_1";
inline constexpr const char* kAttnQkv = ".attn.c_attn";
inline constexpr const char* kAttnProj = ".attn.c_proj";
inline constexpr const char* kLn2 = ".ln_2";
inline constexpr const char* kMlpFc = ".mlp.c_fc";
inline constexpr const char* kMlpProj = ".mlp.c_proj";
inline constexpr const char* kTrunkLnF = "trunk.ln_f";
inline constexpr const char* kTrunkLmHead = "trunk.lm_head";

// VQ-BeT head (MLPs: name.0 .. name.<hidden layers>)
inline constexpr const char* kBin = "head.bin";
inline constexpr const char* kBin1 = "head.bin1";
inline constexpr const char* kBin2 = "head.bin2";
inline constexpr const char* kOffset = "head.offset";
inline constexpr const char* kCodebooks = "head.codebooks";
inline constexpr const char* kDecoder = "head.decoder";

// Diffusion head
inline constexpr const char* kInputEmb = "head.input_emb";
inline constexpr const char* kPosEmb = "head.pos_emb";
inline constexpr const char* kTimePosEmb = "head.time_pos_emb";
inline constexpr const char* kCondObsEmb = "head.cond_obs_emb";
inline constexpr const char* kCondEncoder0 = "head.cond_encoder.0";
inline constexpr const char* kCondEncoder1 = "head.cond_encoder.1";
inline std::string denoiser_layer(int64_t l) { return "head.layers." + std::to_string(l); }
// ... + one of these
inline constexpr const char* kNorm1 = ".norm1";
inline constexpr const char* kSelfQkv = ".self_attn.qkv";
inline constexpr const char* kSelfOut = ".self_attn.out";
inline constexpr const char* kNorm2 = ".norm2";
inline constexpr const char* kCrossQ = ".cross_attn.q";
inline constexpr const char* kCrossKv = ".cross_attn.kv";
inline constexpr const char* kCrossOut = ".cross_attn.out";
inline constexpr const char* kNorm3 = ".norm3";
inline constexpr const char* kFf1 = ".ff1";
inline constexpr const char* kFf2 = ".ff2";
inline constexpr const char* kHeadLnF = "head.ln_f";
inline constexpr const char* kHeadOut = "head.head";

}  // namespace pp::models::keys
