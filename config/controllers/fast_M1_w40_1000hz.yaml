# pam_rt controller (format pam_rt.controller/1): Glover-McFarlane LSDP design, written by pam-rt synth.
# Regenerate with:
#   pam-rt synth --model-set calibration/model_set.yaml --M 1 --w0 40 --A 0 --rate 1000 --factor 1.1 --out config/controllers/fast_M1_w40_1000hz.yaml
# Model set: calibration/model_set.yaml (sha256:61205b30d68bdbc7a470881daa4d4f7798b15d403840ebaff8ca00905c3ca036)
# W1 = ((1/M) s + w0)/(s + A) = ((1/1) s + 40)/(s + 0), W2 = 1; gamma = 1.1 gamma_min.
# epsilon_max = 0.580743, gamma_min = 1.721932, gamma = 1.894125, achieved margin 0.5336.
# Sign convention (feedback: positive): e = y - r [rad], us = Ks e (ks_discrete, Tustin at
# sample_time_s), u = W1 us + u_ff [bar gauge]; W1 runs explicitly (forward Euler, Hanus
# anti-windup). K = W1 Ks W2 with u = K e; negative-feedback form C = -K.
# Do not edit by hand: the numbers belong together.
schema: pam-rt.controller/1
format: pam_rt.controller/1
name: fast_M1_w40_1000hz
feedback: positive
sample_time_s: 0.001
w1: {M: 1.0, w0: 40.0, A: 0.0}
ks_continuous:
  A:
  - [-90.94025983180518, 1.0, 0.0]
  - [-2439.6858897541215, -20.661753659969303, 8961.02505344596]
  - [-5.96989395328892, -0.01645217329690945, -13.564976092334424]
  B:
  - [-90.94025983180518]
  - [-1526.3459381060454]
  - [-5.839341095927096]
  C:
  - [0.13055285736182393, 0.01645217329690945, 13.564976092334424]
  D:
  - [-0.0]
ks_discrete:
  A:
  - [0.9118989931795265, 0.0009461403996066221, 0.004210635328691167]
  - [-2.33342242903456, 0.978323052990577, 8.804186928232175]
  - [-0.005649405161277806, -1.896937621043179e-05, 0.9864419884313248]
  B:
  - [-0.08766865805182267]
  - [-1.4294069823731017]
  - [-0.005528400067066614]
  C:
  - [0.06728998021038327, 0.01620695795146202, 13.54571790071765]
  D:
  - [-0.05497742996708771]
  method: tustin
epsilon_max: 0.5807430664101264
gamma_min: 1.721931879757976
gamma: 1.8941250677337735
factor: 1.1
margin: 0.5336222455543798
model_set: {path: calibration/model_set.yaml, hash: 'sha256:61205b30d68bdbc7a470881daa4d4f7798b15d403840ebaff8ca00905c3ca036'}
nominal: {j: 0.00295, c: 0.0445, k: 2.5638}
relative: {j: 0.2542372881355933, c: 0.2382022471910112, k: 0.45990326858569314}
w2: 1.0
created: '2026-12-22T09:30:08+00:00'
generated_by: pam-rt synth --model-set calibration/model_set.yaml --M 1 --w0 40 --A 0 --rate 1000 --factor
  1.1 --out config/controllers/fast_M1_w40_1000hz.yaml
