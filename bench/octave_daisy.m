% Octave n4sid on the DaISy sets with Van Overschee & De Moor's splits,
% orders and block rows (as bench_core daisy and tests/test_real_data.cpp):
%   octave-cli -q bench/octave_daisy.m SHARED_DATA_REAL_DIR
% Prints "name fit1 fit2 ..." per set: the validation NRMSE fit [%] of the
% free-run simulation, x0 by least squares on the validation data, after
% removing the identification data's means (compare-style).
pkg load control
dir = argv (){1};
sets = {
  "hair_dryer",    "hair_dryer/dryer.dat",             1,     2,          1:500,  501:1000,  4, 15;
  "robot_arm",     "flexible_robot_arm/robot_arm.dat", 1,     2,          1:800,  801:1024,  4, 20;
  "cd_player_arm", "cd_player_arm/CD_player_arm.dat",  [1 2], [3 4],      1:1024, 1025:2048, 8, 15;
  "glass_furnace", "glass_furnace/glassfurnace.dat",   [2 3 4], [5:10],   1:900,  901:1247,  5, 10;
};
for c = 1:rows (sets)
  [name, file, ic, oc, idr, vr, n, s] = sets{c, :};
  D = load ([dir "/" file]);
  u = D(:, ic); y = D(:, oc);
  mu = mean (u(idr, :), 1); my = mean (y(idr, :), 1);
  u = u - mu; y = y - my;
  try
    sys = n4sid (iddata (y(idr, :), u(idr, :), 1), n, "s", s);
  catch err
    printf ("%s failed: %s\n", name, err.message);
    continue;
  end
  A = sys.a; B = sys.b; C = sys.c; Dm = sys.d;
  uv = u(vr, :); yv = y(vr, :); N = rows (uv);
  % Forced response from x = 0 and the free-response regressor C A^k.
  x = zeros (n, 1); yf = zeros (N, columns (yv)); O = zeros (N * columns (yv), n);
  Ak = eye (n);
  for k = 1:N
    yf(k, :) = (C * x + Dm * uv(k, :)')';
    x = A * x + B * uv(k, :)';
    O((k-1)*columns(yv)+1 : k*columns(yv), :) = C * Ak;
    Ak = A * Ak;
  end
  r = reshape ((yv - yf)', [], 1);
  x0 = O \ r;
  yh = yf + reshape (O * x0, columns (yv), [])';
  fit = 100 * (1 - sqrt (sum ((yv - yh) .^ 2, 1)) ./ sqrt (sum ((yv - mean (yv, 1)) .^ 2, 1)));
  printf ("%s", name); printf (" %.1f", fit); printf ("\n");
end
