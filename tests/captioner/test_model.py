"""The captioner's model: loss, the temporal embedding, sampling, save/load, the paper preset's wiring."""

from __future__ import annotations

import pytest
import torch
from captioner_helpers import CAPTIONS, NUM_FRAMES, SIZE, tiny_model

from mdd_core.captioner.model import (
    CaptionerConfig,
    MotionCaptioner,
    build_word_tokenizer,
    clean_caption,
    nucleus_sample,
)
from mdd_core.errors import CheckpointError

TEXTS = [caps[0] for caps in CAPTIONS.values()]


def toy_frames(n: int = 4, seed: int = 0) -> torch.Tensor:
    return torch.randn(n, NUM_FRAMES, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(seed))


def test_loss_decreases_on_toy_data():
    model = tiny_model()
    frames = toy_frames()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        loss = model(frames, TEXTS)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.7 * losses[0]


def test_loss_is_next_token_cross_entropy_over_words_and_eos():
    model = tiny_model().eval()
    frames = toy_frames(2)
    texts = ["a person walks forward.", "a person hops"]
    ids, mask = model.encode_captions(texts)
    assert ids[0, 0] == model.tokenizer.bos_token_id and ids[1, mask[1].sum() - 1] == model.tokenizer.eos_token_id
    with torch.no_grad():
        logits = model._logits(model.prefix(frames), ids, mask)
        q = model.config.num_query_tokens
        terms = []
        for b in range(2):
            for i in range(1, int(mask[b].sum())):
                terms.append(-torch.log_softmax(logits[b, q + i - 1], -1)[ids[b, i]])
        assert float(model.loss(frames, texts)) == pytest.approx(float(torch.stack(terms).mean()), rel=1e-5)


def test_frame_order_matters_through_the_temporal_embedding():
    model = tiny_model().eval()
    frames = toy_frames(1)
    flipped = frames.flip(1)
    with torch.no_grad():
        model.temporal_embedding.normal_(0.0, 1.0, generator=torch.Generator().manual_seed(0))  # as if trained
        a, b = model.encode_frames(frames), model.encode_frames(flipped)
        # At random init the Q-Former reads its inputs weakly (small cross-attention weights), hence the scale.
        assert (a - b).abs().max() > 2e-5
        model.temporal_embedding.zero_()  # control: without it the concatenated tokens are an unordered set
        np_a, np_b = model.encode_frames(frames), model.encode_frames(flipped)
        assert (np_a - np_b).abs().max() < 2e-6  # only the summation order differs
    assert model.temporal_embedding.requires_grad


def test_sampling_is_seeded_and_returns_the_requested_number():
    model = tiny_model().eval()
    frames = toy_frames(2)

    def draw(seed):
        return model.sample(frames, 3, top_p=0.9, generator=torch.Generator().manual_seed(seed))

    first = draw(7)
    assert len(first) == 2 and all(len(c) == 3 for c in first)
    assert all(isinstance(t, str) for c in first for t in c)
    assert draw(7) == first
    assert draw(8) != first
    vocab = set(model.tokenizer.get_vocab()) - {"[PAD]", "[BOS]", "[EOS]", "[UNK]"}
    for text in (t for c in first for t in c):
        assert all(w in vocab for w in text.replace(",", " ,").replace(".", " .").split())


def test_nucleus_keeps_the_smallest_set_reaching_top_p():
    logits = torch.log(torch.tensor([[0.5, 0.3, 0.15, 0.05]]))
    g = torch.Generator().manual_seed(0)
    picks = {int(nucleus_sample(logits, 0.75, g)) for _ in range(200)}
    assert picks == {0, 1}  # 0.5 + 0.3 reaches 0.75; 2 and 3 are cut
    assert {int(nucleus_sample(logits, 1e-6, g)) for _ in range(20)} == {0}


def test_validation_of_inputs():
    model = tiny_model()
    with pytest.raises(ValueError, match="pixel_values"):
        model.encode_frames(torch.zeros(1, NUM_FRAMES + 1, 3, SIZE, SIZE))
    with pytest.raises(ValueError, match="top_p"):
        model.sample(toy_frames(1), 1, top_p=0.0)
    with pytest.raises(ValueError, match="captions for"):
        model.loss(toy_frames(2), ["one caption"])


def test_save_load_round_trip(tmp_path):
    model = tiny_model(seed=3).eval()
    frames = toy_frames(2)
    folder = model.save_pretrained(tmp_path / "captioner")
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors", "tokenizer"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    loaded = MotionCaptioner.from_pretrained(folder)
    with torch.no_grad():
        torch.testing.assert_close(loaded.prefix(frames), model.prefix(frames))
        assert float(loaded.loss(frames, TEXTS[:2])) == pytest.approx(float(model.loss(frames, TEXTS[:2])))
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert loaded.sample(frames, 2, generator=g1) == model.sample(frames, 2, generator=g2)
    other = tiny_model(texts=TEXTS + ["a brand new word"])  # another vocabulary: other shapes
    other.save_pretrained(tmp_path / "other")
    (tmp_path / "other" / "model.safetensors").replace(folder / "model.safetensors")
    with pytest.raises(CheckpointError, match="do not fit"):
        MotionCaptioner.from_pretrained(folder)
    with pytest.raises(CheckpointError, match="captioner folder not found"):
        MotionCaptioner.from_pretrained(tmp_path / "nowhere")


def test_word_tokenizer_round_trips_captions():
    tok = build_word_tokenizer(["A person walks forward, then turns left.", "the person's arm"])
    ids = tok("a person walks forward, then turns left.", add_special_tokens=False)["input_ids"]
    assert tok.unk_token_id not in ids
    assert clean_caption(tok.decode(ids)) == "a person walks forward, then turns left."
    assert clean_caption(tok.decode(tok("the person's arm", add_special_tokens=False)["input_ids"])) == \
        "the person's arm"


def test_paper_preset_needs_the_blip2_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="BLIP-2 folder not found"):
        CaptionerConfig.paper(tmp_path / "blip2-opt-2.7b")


def _tiny_blip2(folder, tok):
    from transformers import Blip2Config, Blip2ForConditionalGeneration

    config = Blip2Config(
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                           image_size=SIZE, patch_size=16),
        qformer_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                            encoder_hidden_size=32, vocab_size=8, max_position_embeddings=16),
        text_config=dict(model_type="opt", vocab_size=len(tok), hidden_size=32, ffn_dim=64, num_hidden_layers=1,
                         num_attention_heads=2, word_embed_proj_dim=32, max_position_embeddings=64),
        num_query_tokens=4,
    )
    torch.manual_seed(0)
    Blip2ForConditionalGeneration(config).save_pretrained(folder)
    tok.save_pretrained(folder)
    return folder


def test_paper_preset_loads_blip2_freezes_the_language_model_and_saves_only_tuned_weights(tmp_path):
    tok = build_word_tokenizer(TEXTS)
    blip2 = _tiny_blip2(tmp_path / "blip2", tok)
    config = CaptionerConfig.paper(blip2, num_frames=NUM_FRAMES)
    assert config.freeze_language_model and config.image_size == SIZE and config.num_query_tokens == 4
    model = MotionCaptioner(config, tok)
    assert not any(p.requires_grad for p in model.language_model.parameters())
    assert all(p.requires_grad for p in model.vision_model.parameters())
    assert all(p.requires_grad for p in model.qformer.parameters())
    model.train()
    assert not model.language_model.training  # frozen means no dropout too
    loss = model(toy_frames(2), TEXTS[:2])
    loss.backward()
    assert model.language_model.get_input_embeddings().weight.grad is None
    assert model.temporal_embedding.grad is not None
    model.eval()
    folder = model.save_pretrained(tmp_path / "tuned")
    from safetensors import safe_open

    with safe_open(folder / "model.safetensors", "pt") as f:
        keys = list(f.keys())
    assert keys and not [k for k in keys if k.startswith("language_model.")]
    loaded = MotionCaptioner.from_pretrained(folder)
    with torch.no_grad():
        frames = toy_frames(1)
        torch.testing.assert_close(loaded.prefix(frames), model.prefix(frames))


def test_minilm_preset_warm_starts_the_language_side_from_the_shipped_weights(tmp_path):
    from mdd_core.captioner.model import load_pretrained_tokenizer
    from mdd_core.text.hsa import load_backbone, resolve_backbone

    config = CaptionerConfig.minilm(num_frames=2, image_size=32, width=32, layers=1, max_caption_tokens=12)
    tokenizer = load_pretrained_tokenizer(config.pretrained_language_model)
    assert (tokenizer.bos_token, tokenizer.eos_token) == ("[CLS]", "[SEP]")
    torch.manual_seed(0)
    model = MotionCaptioner(config, tokenizer)
    encoder, _ = load_backbone(resolve_backbone(config.pretrained_language_model))
    # the decoder's self-attention is the encoder's, the prediction head is new
    torch.testing.assert_close(model.language_model.bert.encoder.layer[2].attention.self.query.weight,
                               encoder.encoder.layer[2].attention.self.query.weight)
    groups = model.optimizer_param_groups()
    lm_ids = {id(p) for p in model.language_model.parameters()}
    assert [g.get("lr_scale", 1.0) for g in groups] == [1.0, 0.1]
    assert {id(p) for p in groups[1]["params"]} == lm_ids and not lm_ids & {id(p) for p in groups[0]["params"]}

    frames = torch.randn(2, 2, 3, 32, 32)
    texts = ["a person walks forward.", "someone jumps twice"]
    loss = model.loss(frames, texts)
    assert torch.isfinite(loss) and float(loss.detach()) > 1.0
    model.save_pretrained(tmp_path / "cap")
    loaded = MotionCaptioner.from_pretrained(tmp_path / "cap")
    torch.testing.assert_close(loaded.loss(frames, texts), model.eval().loss(frames, texts))
    drawn = loaded.sample(frames, 2, max_new_tokens=4, generator=torch.Generator().manual_seed(0))
    assert len(drawn) == 2 and all(len(row) == 2 for row in drawn)


def test_contrastive_loss_trains_the_queries_and_treats_equal_captions_as_matches(tmp_path):
    tok = build_word_tokenizer(["a person walks", "a person jumps", "a person waves"])
    torch.manual_seed(0)
    config = CaptionerConfig.tiny(len(tok), num_frames=2, image_size=32, width=32, layers=1, max_caption_tokens=12)
    config.itc_weight = 0.5
    model = MotionCaptioner(config, tok).eval()  # no dropout: the parts can be compared
    frames = torch.randn(3, 2, 3, 32, 32)
    texts = ["a person walks", "a person jumps", "a person walks"]
    parts = model.training_losses(frames, texts)
    assert set(parts) == {"lm", "itc", "total"}
    torch.testing.assert_close(parts["total"], parts["lm"] + 0.5 * parts["itc"])
    torch.testing.assert_close(parts["lm"], model.loss(frames, texts))
    parts["itc"].backward()
    assert model.itc_projection.weight.grad.abs().sum() > 0 and model.query_tokens.grad.abs().sum() > 0
    assert model.language_model.get_input_embeddings().weight.grad is None  # ITC does not reach the LM
    # by hand: both directions of the InfoNCE, clips 0 and 2 share a caption so each matches both
    with torch.no_grad():
        q = model.encode_frames(frames)
        clips = torch.nn.functional.normalize(model.itc_projection(q).mean(1), dim=-1)
        logits = model.itc_log_scale.exp() * clips @ model.sentence_embeddings(texts).T
        target = torch.tensor([[0.5, 0, 0.5], [0, 1, 0], [0.5, 0, 0.5]])
        want = 0.5 * (torch.nn.functional.cross_entropy(logits, target)
                      + torch.nn.functional.cross_entropy(logits.T, target))
        torch.testing.assert_close(model.contrastive_loss(q, texts), want)
    model.save_pretrained(tmp_path / "cap")
    assert not any(k.startswith("_sentence") for k in model.state_dict())
    loaded = MotionCaptioner.from_pretrained(tmp_path / "cap")
    torch.testing.assert_close(loaded.itc_projection.weight, model.itc_projection.weight)
